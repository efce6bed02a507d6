"""Test fixtures shipped with frtc: synthetic teleop recordings in every container.

See :mod:`frtc_data.testing.teleop` (specs, writer, truth, mapping) and
:mod:`frtc_data.testing.teleop_images` (the frame code) and ``docs/recording.md``.
"""

from frtc_data.testing.teleop import (
    ArmSpec,
    CameraSpec,
    StreamTruth,
    TeleopSpec,
    TeleopTruth,
    recording_path,
    standard_spec,
    teleop_mapping,
    write_teleop_recording,
)
from frtc_data.testing.teleop_images import IMAGE_KINDS, decode_sample_index, patch_colour

__all__ = [
    "IMAGE_KINDS",
    "ArmSpec",
    "CameraSpec",
    "StreamTruth",
    "TeleopSpec",
    "TeleopTruth",
    "decode_sample_index",
    "patch_colour",
    "recording_path",
    "standard_spec",
    "teleop_mapping",
    "write_teleop_recording",
]
