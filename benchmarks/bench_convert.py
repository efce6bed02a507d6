"""Benchmark ``frtc-data convert`` against the work no converter can avoid.

A synthetic teleop recording (the fixture factory ``frtc_data.testing.teleop``): three
480x640 JPEG cameras at 30 Hz, a follower and a leader 7-joint arm at 100 Hz, 60 s
(``--quick``: 5 s), standalone MCAP (ros2 profile, zstd chunks). Measured in one run:

- ``convert``: ``frtc-data convert`` in a subprocess; timesteps/s over the verb itself
  (imports excluded, also the modules the verb imports on first use; they are reported
  apart as ``import_s``) and the subprocess's peak RSS.
- ``limit``: the same JPEG frames (the first ``ticks`` of each camera), each camera on its
  own thread as in the converter, through the bare decoder (``cv2.imdecode``) and the bare
  video encoder (PyAV with LeRobot's default settings: SVT-AV1, yuv420p, its crf/preset/gop).
  ``convert / limit`` is the figure of merit (target >= 0.8).
- ``long``: a recording five times longer through the same subprocess; its peak RSS over the
  60 s one is the memory figure (target <= 1.5).

Run: ``python -m benchmarks.run convert`` (or ``python -m benchmarks.bench_convert``), add
``--quick`` to try a change. The synthetic frames are flat blocks (JPEGs of ~1 kB): they
decode and encode faster than camera images, which makes the converter's fixed costs
weigh more, so the ratio errs on the pessimistic side.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import yaml

from benchmarks.run import is_quick

HEIGHT, WIDTH = 480, 640
CAMERAS = ("front", "left", "right")
FORMAT = "mcap"
FPS = 30
LONG_FACTOR = 5


def bench_spec(duration_s: float) -> Any:
    """The benchmark rig: three 480x640 JPEG cameras at 30 Hz, two 7-joint arms at 100 Hz."""
    from frtc_data.testing.teleop import ArmSpec, CameraSpec, TeleopSpec

    return TeleopSpec(
        duration_s=duration_s,
        cameras=tuple(CameraSpec(name, HEIGHT, WIDTH, "jpeg") for name in CAMERAS),
        arms=(ArmSpec("follower", 7, "state"), ArmSpec("leader", 7, "action")),
        camera_hz=30.0,
        joint_hz=100.0,
        log_jitter_s=0.002,
        header_log_skew_s=0.004,
        seed=0,
    )


def write_recording(folder: Path, duration_s: float) -> tuple[Path, Path, float]:
    """Write the recording and its mapping; returns (recording, mapping, seconds taken)."""
    from frtc_data.testing.teleop import recording_path, teleop_mapping, write_teleop_recording

    spec = bench_spec(duration_s)
    path = recording_path(folder, FORMAT, stem=f"teleop_{int(duration_s)}s")
    started = time.perf_counter()
    write_teleop_recording(path, FORMAT, spec)
    took = time.perf_counter() - started
    mapping = folder / f"mapping_{int(duration_s)}s.yaml"
    mapping.write_text(yaml.safe_dump(teleop_mapping(spec, fps=FPS)))
    return path, mapping, took


def run_converter(recording: Path, mapping: Path, output: Path) -> dict[str, Any]:
    """``frtc-data convert`` in a child process: its timing, ticks and peak RSS."""
    timing = output.with_suffix(".timing.json")
    report = output.with_suffix(".report.json")
    cmd = [sys.executable, "-m", "benchmarks.bench_convert", "--child"]
    cmd += [str(recording), str(mapping), str(output), str(report), str(timing)]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    started = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=Path(__file__).resolve().parents[1], env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f"frtc-data convert exited with {proc.returncode}: {' '.join(cmd)}")
    child = json.loads(timing.read_text())
    ticks = int(json.loads(report.read_text())["totals"]["frames"])
    return {
        "ticks": ticks,
        "convert_s": child["convert_s"],
        "import_s": child["import_s"],
        "process_wall_s": round(wall, 2),
        "timesteps_per_s": ticks / child["convert_s"],
        "peak_rss_mb": usage.ru_maxrss / 1024.0,  # Linux: kilobytes
        "process_cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
        "cpu_ms_per_timestep": 1000.0 * child["convert_cpu_s"] / ticks,
    }


def camera_jpegs(recording: Path, limit: int) -> dict[str, list[bytes]]:
    """The first ``limit`` JPEG payloads of each camera, read with frtc's reader (untimed)."""
    from frtc_data.readers.open import open_recording

    topics = [camera.resolved_topic for camera in bench_spec(1.0).cameras]
    out: dict[str, list[bytes]] = {t: [] for t in topics}
    with open_recording(recording) as rec:
        for msg in rec.messages(topics):
            frames = out[msg.topic]
            if len(frames) < limit:
                frames.append(bytes(msg.decode().data))
    return out


def bare_limit(jpegs: dict[str, list[bytes]], folder: Path) -> dict[str, Any]:
    """Decode + encode every camera's frames on one thread per camera; the unavoidable work."""
    import cv2
    import numpy as np
    from lerobot.configs import RGBEncoderConfig

    config = RGBEncoderConfig()  # LeRobot's defaults, built before the clock starts

    def decode_all(frames: list[bytes]) -> None:
        for data in frames:
            cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)

    def pipeline(frames: list[bytes], path: Path) -> None:
        encoder = _BareEncoder(path, config)
        for data in frames:
            encoder.encode(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB))
        encoder.close()

    first = next(iter(jpegs.values()))
    started = time.perf_counter()
    decode_all(first)
    decode_one_s = time.perf_counter() - started

    threads = [
        threading.Thread(target=pipeline, args=(frames, folder / f"bare_{i}.mp4"))
        for i, frames in enumerate(jpegs.values())
    ]
    started, cpu_started = time.perf_counter(), time.process_time()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    ticks = min(len(f) for f in jpegs.values())
    return {
        "ticks": ticks,
        "wall_s": round(wall, 3),
        "timesteps_per_s": ticks / wall,
        "cpu_ms_per_timestep": 1000.0 * cpu / ticks,
        "jpeg_decode_frames_per_s_one_thread": len(first) / decode_one_s,
        "mean_jpeg_bytes": float(np.mean([len(d) for d in first])),
    }


def _mean_limit(before: dict[str, Any], after: dict[str, Any], ticks: int) -> dict[str, Any]:
    """The limit's figures averaged over its two runs, rates rescaled to ``ticks``."""
    keys = ("timesteps_per_s", "cpu_ms_per_timestep", "jpeg_decode_frames_per_s_one_thread")
    mean = {k: (before[k] + after[k]) / 2 for k in keys}
    return {
        **mean,
        "ticks": ticks,
        "runs": [before, after],
        "mean_jpeg_bytes": before["mean_jpeg_bytes"],
    }


class _BareEncoder:
    """PyAV with LeRobot's default RGB settings; frames in, MP4 out, nothing else."""

    def __init__(self, path: Path, config: Any) -> None:
        import av

        self.av = av
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(
            config.vcodec, FPS, options=config.get_codec_options(None, as_strings=True)
        )
        self.stream.pix_fmt = config.pix_fmt
        self.stream.width, self.stream.height = WIDTH, HEIGHT
        self.stream.time_base = Fraction(1, FPS)
        self.pts = 0

    def encode(self, rgb: Any) -> None:
        frame = self.av.VideoFrame.from_numpy_buffer(rgb, format="rgb24")  # no copy
        frame.pts = self.pts
        self.pts += 1
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def main() -> dict[str, Any]:
    """Run the benchmark; print a summary and return the figures."""
    os.environ.setdefault("SVT_LOG", "1")
    quick = is_quick()
    duration = 5.0 if quick else 60.0
    with tempfile.TemporaryDirectory(prefix="frtc-bench-convert-") as tmp:
        folder = Path(tmp)
        rec, mapping, write_s = write_recording(folder, duration)
        jpegs = camera_jpegs(rec, int(duration * 30))
        before = bare_limit(jpegs, folder)  # the limit is measured around the converter run,
        convert = run_converter(rec, mapping, folder / "out")  # so a busy machine hits both
        after = bare_limit(jpegs, folder)
        limit = _mean_limit(before, after, convert["ticks"])
        del jpegs
        long_rec, long_mapping, long_write_s = write_recording(folder, duration * LONG_FACTOR)
        rec.unlink()
        long = run_converter(long_rec, long_mapping, folder / "out_long")
    figures: dict[str, Any] = {
        "recording_s": duration,
        "quick": quick,
        "convert_timesteps_per_s": round(convert["timesteps_per_s"], 2),
        "limit_timesteps_per_s": round(limit["timesteps_per_s"], 2),
        "convert_over_limit": round(convert["timesteps_per_s"] / limit["timesteps_per_s"], 3),
        "convert_over_limit_cpu": round(
            limit["cpu_ms_per_timestep"] / convert["cpu_ms_per_timestep"], 3
        ),
        "peak_rss_mb": round(convert["peak_rss_mb"], 1),
        "peak_rss_mb_5x": round(long["peak_rss_mb"], 1),
        "rss_5x_over_1x": round(long["peak_rss_mb"] / convert["peak_rss_mb"], 3),
        "convert_timesteps_per_s_5x": round(long["timesteps_per_s"], 2),
        "write_recording_s": round(write_s, 2),
        "write_recording_s_5x": round(long_write_s, 2),
        "convert": convert,
        "limit": limit,
        "long": long,
    }
    print(_summary(figures))
    return figures


def _summary(f: dict[str, Any]) -> str:
    c, lim = f["convert"], f["limit"]
    return "\n".join(
        [
            f"convert: {f['recording_s']:.0f} s recording, 3 x {HEIGHT}x{WIDTH} JPEG @30 Hz, "
            f"2 x 7 joints @100 Hz, {FORMAT}",
            f"  frtc-data convert  {c['timesteps_per_s']:8.2f} timesteps/s "
            f"({c['ticks']} ticks in {c['convert_s']:.1f} s; imports {c['import_s']:.1f} s)",
            f"  decode+encode      {lim['timesteps_per_s']:8.2f} timesteps/s (the limit; "
            f"JPEG decode alone {lim['jpeg_decode_frames_per_s_one_thread']:.0f} frames/s)",
            f"  convert / limit    {f['convert_over_limit']:8.3f}   (target >= 0.8); by CPU time "
            f"{f['convert_over_limit_cpu']:.3f} ({lim['cpu_ms_per_timestep']:.1f} vs "
            f"{c['cpu_ms_per_timestep']:.1f} ms CPU per timestep)",
            f"  peak RSS           {f['peak_rss_mb']:8.1f} MB; {LONG_FACTOR}x longer "
            f"{f['peak_rss_mb_5x']:.1f} MB, ratio {f['rss_5x_over_1x']:.3f} (target <= 1.5)",
        ]
    )


def _child(recording: str, mapping: str, output: str, report: str, timing: str) -> int:
    """Inside the subprocess: import, then time the ``convert`` verb alone."""
    started = time.perf_counter()
    import frtc_data.convert.pipeline  # noqa: F401  (LeRobot, PyAV, OpenCV: not the verb's cost)
    from frtc_data.cli.main import main as frtc_data_main

    _import_lazy_modules()
    import_s = time.perf_counter() - started
    started, cpu_started = time.perf_counter(), time.process_time()
    argv = ["convert", recording, "--mapping", mapping, "--output", output]
    code = frtc_data_main([*argv, "--report", report, "--quiet"])
    convert_s = time.perf_counter() - started
    cpu_s = time.process_time() - cpu_started
    Path(timing).write_text(
        json.dumps({"convert_s": convert_s, "import_s": import_s, "convert_cpu_s": cpu_s})
    )
    return code


def _import_lazy_modules() -> None:
    """Import what the verb imports on first use (readers, ROS type stores, every verb's
    module for the parser): a one-off per process, counted in ``import_s``, not in the rate."""
    import importlib
    import importlib.util

    from rosbags.typesys import Stores

    from frtc_data.cli.main import VERBS

    for module in ("frtc_data.readers.open", *VERBS.values()):
        if importlib.util.find_spec(module) is not None:  # as the CLI lists its verbs
            importlib.import_module(module)
    for store in (Stores.ROS2_KILTED, Stores.ROS1_NOETIC):
        importlib.import_module(f"rosbags.typesys.stores.{store.value}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(_child(*sys.argv[2:7]))
    main()
