"""``frtc-data inspect``: topics, types, counts, rates and capture/log skew of a recording."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "list a recording's topics: type, count, rate, capture/log skew, missing definitions"
EXAMPLE = "frtc-data inspect run1.bag --msg-dir ~/ws/src --json"
_GLOB_CHARS = set("*?[")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the verb's arguments."""
    parser.add_argument(
        "paths",
        type=Path,
        nargs="+",
        metavar="PATH",
        help="a .bag, .mcap, .db3 or rosbag2 folder; several (DIR/*.bag) are inspected in turn "
        "(the parts of a split ROS1 bag, NAME_0.bag NAME_1.bag ..., as one)",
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
    parser.add_argument(
        "--json",
        action="store_true",
        help="print machine-readable JSON (one object; a list of them for several PATHs)",
    )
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
    """Inspect and print each PATH (all are checked to exist before the first is read)."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.inspect import format_report, inspect_recording
    from frtc_data.readers.splits import split_groups

    if args.sample < 1:
        raise FrtcUserError(f"--sample must be at least 1, got {args.sample}")
    for path in args.paths:
        if path.exists():
            continue
        if _GLOB_CHARS & set(str(path)):
            raise FrtcUserError(
                f"{path} does not exist: no file matches this pattern (the shell passes a "
                "pattern that matches nothing on as it is); check the folder and the pattern"
            )
        raise FrtcUserError(f"{path} does not exist")
    payload = []
    for i, parts in enumerate(split_groups(args.paths, salvage=args.salvage)):
        report = inspect_recording(
            parts[0], msg_dirs=args.msg_dirs, salvage=args.salvage, sample=args.sample, parts=parts
        )
        if args.json:
            payload.append(report.to_dict())
        else:
            print(("\n" if i else "") + format_report(report), flush=True)
    if args.json:
        print(json.dumps(payload[0] if len(payload) == 1 else payload, indent=2))
    return 0
