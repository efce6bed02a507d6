"""The simulated-rig demo: record episodes, convert them, replay the dataset, print the summary.

    python -m frtc_data.cli.sim_demo OUTDIR [--episodes N] [--workers N] [--format mcap]

Writes ``OUTDIR/recordings`` (one recording per episode), ``OUTDIR/dataset`` (LeRobot v3),
``OUTDIR/convert_report.json`` and ``OUTDIR/replay.json``; re-running replaces them.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from frtc_data.cli.main import main as frtc_data_main
from frtc_data.cli.runner import seed_arg
from frtc_data.recording import RECORDING_FORMATS


def main(argv: Sequence[str] | None = None) -> int:
    """Run record-sim -> convert -> replay through the ``frtc-data`` verbs."""
    parser = argparse.ArgumentParser(prog="python -m frtc_data.cli.sim_demo", description=__doc__)
    parser.add_argument("outdir", type=Path, help="folder for recordings, dataset and reports")
    parser.add_argument("--episodes", type=int, default=6, help="episodes to record (6)")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (2)")
    parser.add_argument("--format", default="mcap", choices=RECORDING_FORMATS)
    parser.add_argument("--seed", type=seed_arg, default=0)
    args = parser.parse_args(argv)
    out: Path = args.outdir
    recordings, dataset = out / "recordings", out / "dataset"
    started = time.perf_counter()
    record = ["record-sim", "--episodes", str(args.episodes), "--output", str(recordings)]
    record += ["--format", args.format, "--seed", str(args.seed), "--workers", str(args.workers)]
    if _run("record", [*record, "--overwrite"]):
        return 2
    inputs = [str(p) for p in sorted(recordings.glob("episode_*"))]
    convert = ["convert", *inputs, "--preset", "frtc-sim", "--output", str(dataset)]
    convert += ["--workers", str(args.workers), "--report", str(out / "convert_report.json")]
    if _run("convert", [*convert, "--overwrite"]):
        return 2
    replay = ["replay", str(dataset), "--report", str(out / "replay.json"), "--tolerance", "1e-4"]
    status = _run("replay", replay)
    verdict = "replay reproduces the dataset" if status == 0 else "REPLAY DOES NOT MATCH"
    print(f"demo done in {time.perf_counter() - started:.0f} s: {verdict}; dataset at {dataset}")
    return status


def _run(stage: str, argv: list[str]) -> int:
    """Run one ``frtc-data`` verb; non-zero when it failed."""
    print(f"== {stage}: frtc-data {' '.join(argv)}", flush=True)
    status = frtc_data_main(argv)
    if status:
        print(f"demo stopped: {stage} exited with status {status}", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
