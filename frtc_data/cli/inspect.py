"""``frtc-data inspect``: topics, types, counts, rates and capture/log skew of a recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "list a recording's topics: type, count, rate, capture/log skew, missing definitions"
EXAMPLE = "frtc-data inspect run1.bag --msg-dir ~/ws/src --json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the verb's arguments."""
    parser.add_argument(
        "path", type=Path, metavar="PATH", help="a .bag, .mcap, .db3 or rosbag2 folder"
    )
    parser.add_argument(
        "--msg-dir",
        type=Path,
        action="append",
        default=[],
        dest="msg_dirs",
        metavar="DIR",
        help="folder of .msg definitions for types the recording lacks (repeatable)",
    )
    parser.add_argument("--json", action="store_true", help="print machine-readable JSON")
    parser.add_argument(
        "--salvage", action="store_true", help="inspect the readable part of a cut-off recording"
    )
    parser.add_argument(
        "--sample",
        type=int,
        default=200,
        metavar="N",
        help="decode at most N messages per topic for the skew (default 200)",
    )


def run(args: argparse.Namespace) -> int:
    """Inspect and print."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.inspect import format_report, inspect_recording

    if args.sample < 1:
        raise FrtcUserError(f"--sample must be at least 1, got {args.sample}")
    report = inspect_recording(
        args.path, msg_dirs=args.msg_dirs, salvage=args.salvage, sample=args.sample
    )
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(format_report(report))
    return 0
