"""``frtc-data replay``: replay a converted sim dataset's actions and compare its states."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "replay a converted frtc-sim dataset in MuJoCo and report follower-state errors"
EXAMPLE = "frtc-data replay data/sim --episodes 0 1 2 --report replay.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the verb's arguments."""
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="LeRobot dataset folder")
    parser.add_argument(
        "--episodes", type=int, nargs="+", metavar="E", help="episode indices (default: all)"
    )
    parser.add_argument("--report", type=Path, help="write per-episode results (JSON) here")
    parser.add_argument(
        "--tolerance",
        type=float,
        help="exit 1 (with a line on stderr saying what failed) when a state error exceeds "
        "this (>= 0, dataset units) or a recorded success is not reproduced",
    )
    parser.add_argument("--workers", type=int, default=1, help="episodes replayed in parallel")
    parser.add_argument("--quiet", action="store_true", help="print the summary line only")


def run(args: argparse.Namespace) -> int:
    """Replay, print one line per episode and the summary, optionally check a tolerance."""
    from frtc_data.cli.report_files import check_report_path, write_report_json
    from frtc_data.errors import FrtcUserError
    from frtc_data.sim.replay import (
        format_episode,
        format_summary,
        replay_dataset,
        tolerance_failure,
    )

    if args.workers < 1:
        raise FrtcUserError(f"--workers must be at least 1, got {args.workers}")
    if args.tolerance is not None and not args.tolerance >= 0:  # NaN passes no comparison
        raise FrtcUserError(f"--tolerance must be a number >= 0, got {args.tolerance}")
    if args.report is not None:
        check_report_path(args.report)
    from frtc_data.workers import sigterm_interrupts

    with sigterm_interrupts():  # kill or a closed terminal at any point: exit 130, workers end
        results = replay_dataset(args.dataset, args.episodes, workers=args.workers)
    if not args.quiet:
        for result in results:
            print(format_episode(result))
    print(format_summary(results))
    if args.report is not None:
        payload = {"dataset": str(args.dataset), "episodes": [r.to_dict() for r in results]}
        write_report_json(args.report, payload, indent=1, done="the results are printed above")
    if args.tolerance is None:
        return 0
    failure = tolerance_failure(results, args.tolerance)
    if failure is None:
        return 0
    print(f"frtc-data replay: {args.dataset} {failure}", file=sys.stderr)
    return 1
