"""Reading speed of frtc's recording readers against the libraries' own readers.

``frtc_data/readers/ros1.py`` and ``readers/mcap_file.py`` parse their containers by hand
(records, chunks, chunk index) next to the ``rosbags`` and ``mcap`` packages. This measures,
in the same process and on the same files, whether that is worth it:

- ``scan``: every message's topic, log time and raw bytes, in log-time order (what the
  converter's first pass needs). frtc: ``open_recording(path).messages()`` without decoding.
  Reference: the library's own container reader -- ``rosbags.rosbag1.Reader`` /
  ``rosbags.rosbag2.Reader`` ``.messages()``, ``mcap.reader.make_reader(f).iter_messages(
  log_time_order=True)`` -- and rosbags' high-level ``AnyReader``.
- ``decode``: the same plus every message with a known definition deserialised. frtc:
  ``message.decode()``; reference: ``AnyReader.deserialize`` (bags, rosbag2 folders) and
  ``mcap_ros2``'s decoder (MCAP).

Ratios > 1 mean frtc is faster (best of ``repeats`` runs each, alternating). Inputs: the
shared conformance recordings (no cameras) and generated recordings (the synthetic teleop
rig, :mod:`frtc_data.testing.teleop`): a long joints-only one (many small messages) and one
with three 480x640 JPEG cameras, each written in every container.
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
from rosbags.rosbag1 import Reader as Rosbag1Reader
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.typesys import Stores, get_typestore

from frtc_data.readers.open import detect_container, open_recording
from frtc_data.testing.teleop import CameraSpec, recording_path, standard_spec
from frtc_data.testing.teleop import write_teleop_recording as write_teleop

CONFORMANCE = Path(
    os.environ.get("FRTC_CONFORMANCE")
    or Path(__file__).resolve().parents[2] / "shared" / "conformance"
)
REAL = [
    "evo/ROS_example.bag",
    "jsk/pr1012_sensors.bag",
    "rosbagjs/example-lz4.bag",
    "evo/nav2_turtlebot.mcap",
    "evo/tf_example",
]
FORMATS = ("ros1", "ros2", "ros2-sqlite3", "mcap")


def _rates(passes: dict[str, Callable[[], int]], repeats: int) -> dict[str, float]:
    """messages/s of each pass: best of ``repeats`` runs, the passes interleaved."""
    best = dict.fromkeys(passes, float("inf"))
    counts: dict[str, int] = {}
    for _ in range(repeats):
        for name, run in passes.items():
            start = time.perf_counter()
            counts[name] = run()
            best[name] = min(best[name], time.perf_counter() - start)
    if len(set(counts.values())) != 1:
        raise RuntimeError(f"the readers disagree on the message count: {counts}")
    return {name: counts[name] / best[name] for name in passes}


def _frtc(path: Path, decode: bool) -> int:
    with open_recording(path) as rec:
        found = {name for name, info in rec.topics().items() if info.definition_found}
        n = 0
        for message in rec.messages():
            if decode and message.topic in found:
                message.decode()
            n += 1
        return n


def _library_scan(path: Path) -> int:
    """The library's own container reader, raw bytes in log-time order."""
    if detect_container(path) == "mcap":
        with path.open("rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages(log_time_order=True))
    reader_type = Rosbag1Reader if detect_container(path) == "ros1" else Rosbag2Reader
    with reader_type(path) as reader:
        return sum(1 for _ in reader.messages())


def _any_reader(path: Path, decode: bool) -> int:
    if detect_container(path) == "mcap" and decode:
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            return sum(1 for _ in reader.iter_decoded_messages(log_time_order=True))
    if detect_container(path) == "mcap":
        return _library_scan(path)
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as bag:
        n = 0
        for connection, _, raw in bag.messages():
            if decode:
                bag.deserialize(raw, connection.msgtype)
            n += 1
        return n


def _measure(label: str, path: Path, repeats: int) -> dict[str, Any]:
    rates = _rates(
        {
            "frtc_scan": lambda: _frtc(path, False),
            "library_scan": lambda: _library_scan(path),
            "anyreader_scan": lambda: _any_reader(path, False),
        },
        repeats,
    )
    rates |= _rates(
        {"frtc_decode": lambda: _frtc(path, True), "ref_decode": lambda: _any_reader(path, True)},
        repeats,
    )
    row: dict[str, Any] = {f"{k}_msgs_s": v for k, v in rates.items()}
    row["container"] = detect_container(path)
    row["messages"] = _frtc(path, False)
    row["bytes"] = _size(path)
    row["scan_ratio"] = rates["frtc_scan"] / rates["library_scan"]
    row["scan_ratio_anyreader"] = rates["frtc_scan"] / rates["anyreader_scan"]
    row["decode_ratio"] = rates["frtc_decode"] / rates["ref_decode"]
    print(
        f"{label:34s} {row['container']:15s} {row['messages']:7d} msgs  scan "
        f"{rates['frtc_scan']:8.0f}/s  x{row['scan_ratio']:5.2f} library "
        f"x{row['scan_ratio_anyreader']:5.2f} AnyReader  decode {rates['frtc_decode']:7.0f}/s "
        f"x{row['decode_ratio']:4.2f}",
        flush=True,
    )
    return row


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def main() -> dict[str, Any]:
    """Run the comparison; returns figures by recording."""
    quick = os.environ.get("FRTC_BENCH_QUICK") == "1"
    repeats = 1 if quick else 3
    results: dict[str, Any] = {}
    print(f"frtc readers vs the libraries' readers (best of {repeats}; xN = frtc/library)")
    for name in REAL[:2] if quick else REAL:
        if (CONFORMANCE / name).exists():
            results[name] = _measure(name, CONFORMANCE / name, repeats)
    cams = tuple(CameraSpec(c, 480, 640, "jpeg") for c in ("cam_f", "cam_l", "cam_r"))
    generated = {
        "joints-only": standard_spec(duration_s=20.0 if quick else 300.0, cameras=()),
        "3cam": standard_spec(duration_s=2.0 if quick else 10.0, cameras=cams),
    }
    with tempfile.TemporaryDirectory(prefix="frtc-bench-readers-") as tmp:
        for kind, spec in generated.items():
            for fmt in FORMATS:
                path = recording_path(tmp, fmt, stem=f"{kind}_{fmt}".replace("-", "_"))
                write_teleop(path, fmt, spec)
                label = f"teleop {kind} {spec.duration_s:.0f} s"
                results[f"teleop-{kind}-{fmt}"] = _measure(label, path, repeats)
    return results


if __name__ == "__main__":
    main()
