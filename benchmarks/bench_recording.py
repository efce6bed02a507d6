"""Writing speed of ``RecordingWriter`` in every format, against bare file writes.

The workload is the convert benchmark's rig: three 480x640 JPEG cameras at 30 Hz and two
7-joint arms at 100 Hz (60 s; 5 s with ``--quick``). Frames are JPEG-encoded once up front
(a pool of 32 textured pattern frames) so the figure is the writer's own cost. In the same
process the baseline writes the same payload bytes to a plain file, one ``write`` per
message: ``ratio`` = writer MB/s / baseline MB/s (1.0 = the writer adds nothing). The
factory line is the end-to-end rate of ``write_teleop_recording`` (rendering and JPEG
encoding included), as recorded seconds per wall-clock second.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.recording import RECORDING_FORMATS, RecordingWriter
from frtc_data.testing.teleop import ArmSpec, CameraSpec, TeleopSpec, recording_path
from frtc_data.testing.teleop import write_teleop_recording as write_teleop
from frtc_data.testing.teleop_images import FrameRenderer

CAMERAS = ("cam_high", "cam_left", "cam_right")
NS = 1_000_000_000


def _workload(duration_s: float) -> list[tuple[str, str, int, dict[str, Any]]]:
    """Messages of the rig in log-time order; images share a pool of pre-encoded frames."""
    render = FrameRenderer(480, 640, "jpeg", texture=20)
    pool = [render(i)[1] for i in range(32)]
    events: list[tuple[int, int, str, str, dict[str, Any]]] = []
    for k in range(int(duration_s * 30)):
        t = NS + k * NS // 30
        for c, cam in enumerate(CAMERAS):
            msg = {"header": {"stamp": t, "frame_id": cam}, **pool[(k + c) % len(pool)]}
            events.append((t + 1000 * c, 0, f"/{cam}/image_raw/compressed",
                           "sensor_msgs/msg/CompressedImage", msg))  # fmt: skip
    names = [f"j{q}" for q in range(7)]
    for k in range(int(duration_s * 100)):
        t = NS + k * NS // 100
        for arm in ("follower", "leader"):
            msg = {"header": {"stamp": t}, "name": names, "position": np.full(7, 0.1 * k),
                   "velocity": np.zeros(7), "effort": np.zeros(7)}  # fmt: skip
            events.append((t, 1, f"/{arm}/joint_states", "sensor_msgs/msg/JointState", msg))
    events.sort(key=lambda e: (e[0], e[1]))
    return [(topic, msgtype, t, msg) for t, _, topic, msgtype, msg in events]


def _payload_bytes(msg: dict[str, Any]) -> bytes:
    data = msg.get("data")
    if data is not None:
        return np.asarray(data).tobytes()
    return b"".join(np.asarray(msg[k]).tobytes() for k in ("position", "velocity", "effort"))


def _baseline(folder: Path, workload: list[tuple[str, str, int, dict[str, Any]]]) -> float:
    """Seconds to write the payload bytes to a plain file, one write per message."""
    blobs = [_payload_bytes(msg) for *_, msg in workload]
    start = time.perf_counter()
    with (folder / "baseline.bin").open("wb") as out:
        for blob in blobs:
            out.write(blob)
    return time.perf_counter() - start


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(f.stat().st_size for f in path.iterdir())


def main() -> dict[str, Any]:
    """Run the benchmark, print a summary and return the figures."""
    quick = os.environ.get("FRTC_BENCH_QUICK") == "1"
    duration = 5.0 if quick else 60.0
    workload = _workload(duration)
    results: dict[str, Any] = {"duration_s": duration, "messages": len(workload), "formats": {}}
    folder = Path(tempfile.mkdtemp(prefix="frtc-bench-recording-"))
    try:
        base_s = _baseline(folder, workload)
        payload_mb = sum(len(_payload_bytes(m)) for *_, m in workload) / 1e6
        results["baseline_mb_s"] = payload_mb / base_s
        for fmt in RECORDING_FORMATS:
            path = recording_path(folder, fmt)
            start = time.perf_counter()
            with RecordingWriter(path, fmt) as writer:
                for topic, msgtype, t, msg in workload:
                    writer.write(topic, msgtype, t, msg)
            seconds = time.perf_counter() - start
            results["formats"][fmt] = {
                "messages_per_s": len(workload) / seconds,
                "mb_per_s": payload_mb / seconds,
                "ratio_vs_file_write": (payload_mb / seconds) / results["baseline_mb_s"],
                "realtime_factor": duration / seconds,
                "size_mb": _size(path) / 1e6,
            }
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        spec = TeleopSpec(
            duration_s=duration / 2,
            cameras=tuple(CameraSpec(c, 480, 640, "jpeg", texture=20) for c in CAMERAS),
            arms=(ArmSpec("follower", 7, "state"), ArmSpec("leader", 7, "action")),
            log_jitter_s=0.002,
        )
        start = time.perf_counter()
        write_teleop(recording_path(folder, "mcap"), "mcap", spec)
        results["factory_realtime_factor_mcap"] = spec.duration_s / (time.perf_counter() - start)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    _print(results)
    return results


def _print(results: dict[str, Any]) -> None:
    print(f"recording writers: {results['messages']} messages, {results['duration_s']:.0f} s "
          f"of 3x480x640 JPEG @30 Hz + 2x7 joints @100 Hz; "
          f"file-write baseline {results['baseline_mb_s']:.0f} MB/s")  # fmt: skip
    for fmt, r in results["formats"].items():
        print(f"  {fmt:14s} {r['messages_per_s']:8.0f} msg/s {r['mb_per_s']:7.1f} MB/s "
              f"ratio {r['ratio_vs_file_write']:.2f}  {r['realtime_factor']:6.1f}x real time  "
              f"{r['size_mb']:6.1f} MB")  # fmt: skip
    print(f"  factory (render + JPEG + mcap): "
          f"{results['factory_realtime_factor_mcap']:.1f}x real time")  # fmt: skip


if __name__ == "__main__":
    main()
