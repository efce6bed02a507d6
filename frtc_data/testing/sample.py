"""A real conversion of recordings frtc makes itself: ``python -m frtc_data.testing.sample DIR``.

Writes three synthetic teleop recordings (a ROS1 bag, a rosbag2 folder with MCAP storage and a
standalone MCAP; two cameras and two 6-joint arms, with log-time jitter and a header/log skew)
into ``OUTDIR/recordings``, converts them into one LeRobot dataset at ``OUTDIR/dataset`` (one
episode each), writes ``OUTDIR/report.json`` and ``OUTDIR/mapping.yaml``, then loads the
dataset with ``LeRobotDataset`` and checks every 7th camera frame against the recordings' truth.
Rerunning replaces what an earlier run wrote (and nothing else).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
import yaml

from frtc_data.errors import FrtcUserError

FORMATS = ("ros1", "ros2", "mcap")
MARKER = ".frtc-sample"


def prepare(outdir: Path) -> None:
    """Create ``outdir``; replace it only when an earlier sample run made it."""
    if outdir.exists() and any(outdir.iterdir()):
        if not (outdir / MARKER).is_file():
            raise FrtcUserError(
                f"{outdir} exists and was not made by the sample: choose another OUTDIR"
            )
        shutil.rmtree(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / MARKER).write_text("written by python -m frtc_data.testing.sample\n")


def run(outdir: Path, duration_s: float = 3.0) -> dict:
    """Write the recordings, convert them, verify the dataset; returns the report."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frtc_data.convert.mapping import parse_mapping
    from frtc_data.convert.pipeline import ConvertOptions, convert
    from frtc_data.convert.report import summary, write_report
    from frtc_data.testing.teleop import (
        recording_path,
        standard_spec,
        teleop_mapping,
        write_teleop_recording,
    )

    prepare(outdir)
    (outdir / "recordings").mkdir()
    truths = []
    for seed, fmt in enumerate(FORMATS):
        spec = standard_spec(duration_s=duration_s, seed=seed)
        path = recording_path(outdir / "recordings", fmt, stem=f"teleop-{fmt}")
        truths.append(write_teleop_recording(path, fmt, spec))
        print(f"recorded {path} ({truths[-1].message_count} messages, {fmt})")
    mapping = teleop_mapping(truths[0].spec, fps=30)
    (outdir / "mapping.yaml").write_text(yaml.safe_dump(mapping, sort_keys=False))
    report = convert(
        [t.path for t in truths], parse_mapping(mapping), outdir / "dataset", ConvertOptions()
    )
    write_report(report, outdir / "report.json")
    print(summary(report))
    dataset = LeRobotDataset("frtc/sample", root=outdir / "dataset", video_backend="pyav")
    checked = verify(dataset, truths, report)
    print(
        f"LeRobotDataset loads {outdir / 'dataset'}: {dataset.meta.total_episodes} episodes, "
        f"{dataset.meta.total_frames} frames; {checked} camera frames match the recordings"
    )
    return report


def verify(dataset: object, truths: list, report: dict) -> int:
    """Check each camera frame's coded sample index against the truth; returns frames checked."""
    from frtc_data.testing.teleop_images import decode_sample_index

    checked, row = 0, 0
    for truth, episode in zip(truths, report["episodes"], strict=True):
        ticks = episode["start_ns"] + (np.arange(episode["frames"]) * 1_000_000_000 + 15) // 30
        for cam in truth.spec.cameras:
            stream = truth[cam.resolved_topic]
            expected = stream.sample[stream.select(ticks)]
            for f in range(0, episode["frames"], 7):
                chw = dataset[row + f][f"observation.images.{cam.name}"].numpy()  # type: ignore[index]
                rgb = (np.transpose(chw, (1, 2, 0)) * 255).round().astype(np.uint8)
                if decode_sample_index(rgb) != int(expected[f]):
                    raise RuntimeError(f"frame {row + f} of {cam.name} is not sample {expected[f]}")
                checked += 1
        row += episode["frames"]
    return checked


def main(argv: list[str] | None = None) -> int:
    """Entry point (``python -m frtc_data.testing.sample OUTDIR``)."""
    parser = argparse.ArgumentParser(
        prog="python -m frtc_data.testing.sample", description=__doc__.splitlines()[0]
    )
    parser.add_argument("outdir", type=Path, help="folder for the recordings, dataset and report")
    parser.add_argument("--duration", type=float, default=3.0, help="seconds per recording")
    args = parser.parse_args(argv)
    try:
        run(args.outdir, args.duration)
    except FrtcUserError as err:
        print(f"sample: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
