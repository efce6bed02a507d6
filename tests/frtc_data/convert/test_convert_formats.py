"""End to end on synthetic teleop recordings in every container (the fixture factory).

Each camera frame codes its sample index, so the test knows exactly which sample the
converter put in each frame and compares it with the truth's own as-of selection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from frtc_data.convert.mapping import parse_mapping
from frtc_data.convert.pipeline import ConvertOptions, convert
from frtc_data.recording import RECORDING_FORMATS
from frtc_data.testing.teleop import (
    TeleopTruth,
    recording_path,
    standard_spec,
    teleop_mapping,
    write_teleop_recording,
)
from frtc_data.testing.teleop_images import decode_sample_index, patch_colour

pytestmark = pytest.mark.integration


def frames_of(ds: LeRobotDataset, key: str) -> list[np.ndarray]:
    """Every frame of a camera as RGB uint8 ``[H, W, 3]``."""
    out = []
    for i in range(ds.meta.total_frames):
        chw = ds[i][key].numpy()
        out.append((np.transpose(chw, (1, 2, 0)) * 255).round().astype(np.uint8))
    return out


def check_against_truth(ds: LeRobotDataset, truth: TeleopTruth, fps: int) -> None:
    spec = truth.spec
    sensors = [c.resolved_topic for c in spec.cameras] + [a.resolved_topic for a in spec.arms]
    ticks = truth.tick_grid(fps, sensors)
    assert ds.meta.total_frames == ticks.size
    for cam in spec.cameras:
        stream = truth[cam.resolved_topic]
        expected = stream.sample[stream.select(ticks)]
        frames = frames_of(ds, f"observation.images.{cam.name}")
        got = [decode_sample_index(f) for f in frames]
        assert got == expected.tolist(), cam.name
        red = patch_colour(frames[0], "red")
        assert red[0] > 180 and red[1] < 80 and red[2] < 80, f"{cam.name} is not RGB: {red}"
    state = np.stack([ds[i]["observation.state"].numpy() for i in range(ticks.size)])
    truth_state = np.concatenate(
        [
            truth[a.resolved_topic].position[truth[a.resolved_topic].select(ticks)]
            for a in spec.state_arms
        ],
        axis=1,
    )
    np.testing.assert_array_equal(state, truth_state.astype(np.float32))


@pytest.mark.parametrize("fmt", RECORDING_FORMATS)
def test_every_container_converts_to_the_exact_frames(tmp_path: Path, fmt: str) -> None:
    spec = standard_spec(out_of_order=2, duplicates=2, duration_s=1.0)
    path = recording_path(tmp_path, fmt)
    truth = write_teleop_recording(path, fmt, spec)
    out = tmp_path / "ds"
    report = convert(
        [path], parse_mapping(teleop_mapping(spec)), out, ConvertOptions(progress=False)
    )
    ds = LeRobotDataset("frtc/t", root=out, video_backend="pyav")
    check_against_truth(ds, truth, 30)
    names = ds.meta.features["observation.state"]["names"]
    assert names == truth[spec.state_arms[0].resolved_topic].joint_names
    for acc in report["inputs"][0]["topics"].values():
        assert acc["messages"] == acc["used"] + sum(acc["unused"].values())
    assert report["inputs"][0]["topics"][spec.cameras[0].resolved_topic]["messages"] == len(
        truth[spec.cameras[0].resolved_topic]
    )


def test_resize_and_split_on_markers(tmp_path: Path) -> None:
    spec = standard_spec(duration_s=2.0, episode_starts_s=(0.3, 1.2))
    path = recording_path(tmp_path, "mcap")
    truth = write_teleop_recording(path, "mcap", spec)
    mapping = teleop_mapping(spec, fps=10, resize=(24, 32))
    out = tmp_path / "ds"
    report = convert([path], parse_mapping(mapping), out, ConvertOptions(progress=False))
    ds = LeRobotDataset("frtc/t", root=out, video_backend="pyav")
    assert ds.meta.total_episodes == 2
    assert tuple(ds.meta.features["observation.images.front"]["shape"]) == (24, 32, 3)
    marker = truth[spec.marker_topic]
    starts = [e["start_ns"] for e in report["episodes"]]
    # the marker (no header) lands on the header clock at its log time minus the median skew
    for start, log in zip(starts, marker.log_ns.tolist(), strict=True):
        assert abs(start - (log - 5_000_000)) < 3_000_000
    tasks = {ds[0]["task"], ds[ds.meta.total_frames - 1]["task"]}
    assert tasks == set(marker.texts)
    cam = truth[spec.cameras[0].resolved_topic]
    for episode in report["episodes"]:
        ticks = episode["start_ns"] + (np.arange(episode["frames"]) * 1_000_000_000 + 5) // 10
        first = sum(e["frames"] for e in report["episodes"][: episode["index"]])
        frames = [
            (np.transpose(ds[first + i]["observation.images.front"].numpy(), (1, 2, 0)) * 255)
            .round()
            .astype(np.uint8)
            for i in range(episode["frames"])
        ]
        assert [decode_sample_index(f) for f in frames] == cam.sample[cam.select(ticks)].tolist()


def test_aloha_preset_on_the_cobot_magic_layout(tmp_path: Path) -> None:
    from frtc_data.presets import resolve_mapping
    from frtc_data.testing.teleop import ArmSpec, CameraSpec, TeleopSpec

    cams = tuple(
        CameraSpec(n, 48, 64, "rgb8", topic=f"/camera_{n}/color/image_raw") for n in ("f", "l", "r")
    )
    arms = tuple(
        ArmSpec(
            f"{role}_{side}",
            7,
            "state" if role == "puppet" else "action",
            topic=f"/{role}/joint_{side}",
        )
        for role in ("puppet", "master")
        for side in ("left", "right")
    )
    spec = TeleopSpec(duration_s=1.0, cameras=cams, arms=arms)
    path = recording_path(tmp_path, "ros1")
    truth = write_teleop_recording(path, "ros1", spec)
    out = tmp_path / "ds"
    convert([path], resolve_mapping(None, "aloha"), out, ConvertOptions(progress=False))
    ds = LeRobotDataset("frtc/aloha", root=out, video_backend="pyav")
    assert ds.meta.robot_type == "aloha" and ds.fps == 30
    assert tuple(ds.meta.features["observation.state"]["shape"]) == (14,)
    assert tuple(ds.meta.features["action"]["shape"]) == (14,)
    topics = [c.resolved_topic for c in cams] + [a.resolved_topic for a in arms]
    ticks = truth.tick_grid(30, topics)
    assert ds.meta.total_frames == ticks.size
    front = truth["/camera_f/color/image_raw"]
    got = [decode_sample_index(f) for f in frames_of(ds, "observation.images.cam_high")]
    assert got == front.sample[front.select(ticks)].tolist()
