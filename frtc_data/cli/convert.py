"""``frtc-data convert``: teleop recordings (ROS1 bag, ROS2 bag, MCAP) -> a LeRobot v3 dataset."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from frtc_data.workers import sigterm_interrupts

HELP = "convert recordings (.bag, rosbag2 folders, .mcap) into a LeRobot v3 dataset"
EXAMPLE = (
    "frtc-data convert run1.bag run2.mcap --mapping rig.yaml --output data/rig --report r.json"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the verb's arguments."""
    parser.add_argument("inputs", nargs="+", type=Path, metavar="INPUT", help="recordings")
    parser.add_argument("--mapping", type=Path, help="mapping YAML (topics -> features)")
    parser.add_argument("--preset", help="a built-in mapping (e.g. aloha); --mapping overlays it")
    parser.add_argument("--output", type=Path, required=True, help="dataset folder to create")
    parser.add_argument("--report", type=Path, help="write the conversion report (JSON) here")
    parser.add_argument("--workers", type=int, default=1, help="inputs converted in parallel")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --output")
    parser.add_argument(
        "--salvage", action="store_true", help="convert the readable prefix of damaged inputs"
    )
    parser.add_argument(
        "--msg-dir",
        type=Path,
        action="append",
        default=[],
        dest="msg_dirs",
        help="folder of .msg definitions for types the recording lacks (repeatable)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run(args: argparse.Namespace) -> int:
    """Convert, print a summary, write the report."""
    from frtc_data.cli.report_files import check_report_path, write_report_json
    from frtc_data.convert.pipeline import ConvertOptions, convert
    from frtc_data.convert.report import summary
    from frtc_data.errors import FrtcUserError
    from frtc_data.presets import resolve_mapping

    if args.workers < 1:
        raise FrtcUserError(f"--workers must be at least 1, got {args.workers}")
    mapping = resolve_mapping(args.mapping, args.preset)
    check_sim_preset(args.inputs, args.preset, mapping.fps)
    if args.report is not None:
        check_report_path(args.report)
    options = ConvertOptions(
        overwrite=args.overwrite,
        salvage=args.salvage,
        msg_dirs=tuple(args.msg_dirs),
        workers=args.workers,
        progress=not args.quiet,
    )
    with sigterm_interrupts():
        report = convert(args.inputs, mapping, args.output, options)
    if args.report is not None:
        write_report_json(args.report, report, done=f"the dataset is written to {args.output}")
    if not args.quiet:
        print(summary(report))
        if args.report is not None:
            print(f"report: {args.report}")
    sys.stdout.flush()
    return 0


def check_sim_preset(inputs: list[str], preset: str | None, fps: int) -> None:
    """Built-in scene recordings converted with the preset of a scene of other physics, or at
    another rate than the one they were recorded at (``fps``: the mapping's), are refused.

    The preset's ``robot_type`` tells replay and validation which physics to rebuild, so
    push-slide recordings as ``frtc-sim`` would claim the push scene's friction. (push and
    push-relative are the same recordings, stored as absolute or relative actions: either
    preset is right for both.) The scene steps once per recorded frame, so a dataset resampled
    to another rate no longer replays the recorded commands. Read from the ``record_sim.json``
    that ``record-sim`` and ``record-rollouts`` write beside the recordings."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.sim.scenes import SCENES

    by_preset = {v.preset: v for v in SCENES.values()}
    if preset not in by_preset:
        return
    for folder in sorted({Path(i).parent for i in inputs}):
        summary = folder / "record_sim.json"
        try:
            recorded = json.loads(summary.read_text())
        except (OSError, ValueError):
            continue  # no summary (recordings copied elsewhere): nothing to say
        name = recorded.get("scene") if isinstance(recorded, dict) else None
        scene = SCENES.get(name) if isinstance(name, str) else None
        if scene is not None and scene.sliding_friction != by_preset[preset].sliding_friction:
            raise FrtcUserError(
                f"{folder} holds recordings of the built-in scene {scene.name} ({summary}), "
                f"whose physics differ from {by_preset[preset].name}'s that --preset {preset} "
                f"claims: convert them with --preset {scene.preset}"
            )
        rate = recorded.get("fps") if isinstance(recorded, dict) else None
        if scene is not None and isinstance(rate, int) and rate != fps:
            raise FrtcUserError(
                f"{folder} holds recordings at {rate} fps ({summary}), but the mapping converts "
                f"at {fps} fps, which would resample the scene's control steps: add 'fps: {rate}' "
                f"in a --mapping over --preset {preset} (printf 'fps: {rate}\\n' > "
                f"fps{rate}.yaml; --mapping fps{rate}.yaml)"
            )
