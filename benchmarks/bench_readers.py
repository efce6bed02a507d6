"""Reading speed of frtc's recording readers against the libraries' own readers.

For each recording, in the same process: messages/s of a timestamp-only pass and of a
decode-everything pass through ``frtc_data.readers``, and the same two passes through
the reference reader (rosbags ``AnyReader`` for bags and rosbag2 folders, ``mcap``'s
``make_reader`` + ``mcap_ros2`` for MCAP). Ratios > 1 mean frtc is faster. The inputs
are the shared conformance recordings (no cameras) and a synthetic teleop recording
with three 480x640 JPEG cameras written in each container.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from frtc_data.readers.open import open_recording
from frtc_data.testing.teleop import CameraSpec, recording_path, standard_spec
from frtc_data.testing.teleop import write_teleop_recording as write_teleop

CONFORMANCE = Path(
    os.environ.get("FRTC_CONFORMANCE")
    or Path(__file__).resolve().parents[2] / "shared" / "conformance"
)
REAL = [
    "evo/ROS_example.bag",
    "jsk/pr1012_sensors.bag",
    "evo/nav2_turtlebot.mcap",
    "evo/tf_example",
]


def _rate(count_fn: Callable[[], int], repeats: int) -> float:
    best = float("inf")
    count = 0
    for _ in range(repeats):
        start = time.perf_counter()
        count = count_fn()
        best = min(best, time.perf_counter() - start)
    return count / best


def _frtc(path: Path, decode: bool) -> int:
    with open_recording(path) as rec:
        found = {name for name, info in rec.topics().items() if info.definition_found}
        n = 0
        for message in rec.messages():
            if decode and message.topic in found:
                message.decode()
            n += 1
        return n


def _reference(path: Path, decode: bool) -> int:
    if path.suffix == ".mcap":
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            if decode:
                return sum(1 for _ in reader.iter_decoded_messages(log_time_order=True))
            return sum(1 for _ in reader.iter_messages(log_time_order=True))
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as bag:
        n = 0
        for connection, _, raw in bag.messages():
            if decode:
                bag.deserialize(raw, connection.msgtype)
            n += 1
        return n


def _measure(label: str, path: Path, repeats: int) -> dict[str, float]:
    row = {
        "frtc_scan_msgs_s": _rate(lambda: _frtc(path, False), repeats),
        "ref_scan_msgs_s": _rate(lambda: _reference(path, False), repeats),
        "frtc_decode_msgs_s": _rate(lambda: _frtc(path, True), repeats),
        "ref_decode_msgs_s": _rate(lambda: _reference(path, True), repeats),
    }
    row["scan_ratio"] = row["frtc_scan_msgs_s"] / row["ref_scan_msgs_s"]
    row["decode_ratio"] = row["frtc_decode_msgs_s"] / row["ref_decode_msgs_s"]
    print(
        f"{label:42s} scan {row['frtc_scan_msgs_s']:9.0f}/s ({row['scan_ratio']:.2f}x)  "
        f"decode {row['frtc_decode_msgs_s']:9.0f}/s ({row['decode_ratio']:.2f}x)"
    )
    return row


def main() -> dict[str, Any]:
    """Run the comparison; returns figures by recording."""
    quick = os.environ.get("FRTC_BENCH_QUICK") == "1"
    repeats = 1 if quick else 3
    results: dict[str, Any] = {}
    print("frtc readers vs reference readers (best of", repeats, "runs; ratio = frtc/ref)")
    for name in REAL[:2] if quick else REAL:
        if (CONFORMANCE / name).exists():
            results[name] = _measure(name, CONFORMANCE / name, repeats)
    cams = tuple(CameraSpec(c, 480, 640, "jpeg") for c in ("cam_f", "cam_l", "cam_r"))
    spec = standard_spec(duration_s=2.0 if quick else 10.0, cameras=cams)
    with tempfile.TemporaryDirectory(prefix="frtc-bench-readers-") as tmp:
        for fmt in ("ros1", "ros2", "ros2-sqlite3", "mcap"):
            path = recording_path(tmp, fmt)
            write_teleop(path, fmt, spec)
            results[f"teleop-3cam-{fmt}"] = _measure(f"teleop 3x480x640 jpeg, {fmt}", path, repeats)
    return results


if __name__ == "__main__":
    main()
