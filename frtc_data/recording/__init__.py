"""Recording writers: one streaming API for ROS 1 bags, rosbag2 folders and MCAP files.

    from frtc_data.recording import RecordingWriter, RECORDING_FORMATS
    with RecordingWriter(path, fmt) as w:           # fmt in RECORDING_FORMATS
        w.write(topic, msgtype, log_time_ns, msg)   # msg: nested dict of ROS fields

See ``docs/recording.md`` for the formats and the message layout of each.
"""

from frtc_data.recording.formats import FORMAT_INFO, RECORDING_FORMATS, FormatInfo
from frtc_data.recording.rostypes import normalize_msgtype, ros1_msgtype, time_ns_to_stamp
from frtc_data.recording.writer import RecordingWriter

__all__ = [
    "FORMAT_INFO",
    "RECORDING_FORMATS",
    "FormatInfo",
    "RecordingWriter",
    "normalize_msgtype",
    "ros1_msgtype",
    "time_ns_to_stamp",
]
