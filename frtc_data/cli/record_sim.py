"""``frtc-data record-sim``: record scripted-teleop episodes of the built-in MuJoCo scene."""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

from frtc_data.cli.runner import seed_arg

HELP = "record scripted teleop episodes of the built-in MuJoCo push scene as rig recordings"
EXAMPLE = "frtc-data record-sim --episodes 20 --output rec/sim --format mcap --seed 0 --workers 2"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the verb's arguments."""
    from frtc_data.recording import RECORDING_FORMATS
    from frtc_data.sim.scenes import DEFAULT_SCENE, OPERATORS, SCENES

    parser.add_argument("--episodes", type=int, required=True, help="number of episodes")
    parser.add_argument("--output", type=Path, required=True, help="folder for the recordings")
    parser.add_argument(
        "--format", default="mcap", choices=RECORDING_FORMATS, help="recording format (mcap)"
    )
    parser.add_argument("--seed", type=seed_arg, default=0, help="base seed (episode i: (seed, i))")
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(96, 96),
        metavar=("H", "W"),
        help="camera size (96 96)",
    )
    parser.add_argument(
        "--fps", type=int, default=30, help="control and camera rate, a divisor of 600 (30)"
    )
    parser.add_argument(
        "--scene", default=DEFAULT_SCENE,
        help=f"built-in scene ({', '.join(SCENES)}; default {DEFAULT_SCENE}): push-relative "
        "records as push, with another preset; push-slide changes the puck's friction",
    )  # fmt: skip
    parser.add_argument(
        "--operator", default="human", choices=OPERATORS,
        help="the scripted teleoperator: human (per-episode speed, tremor, hesitations; default) "
        "or steady (one speed, none of them: its chunks are forecastable)",
    )  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, help="episodes recorded in parallel")
    parser.add_argument("--overwrite", action="store_true", help="replace earlier recordings")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run(args: argparse.Namespace) -> int:
    """Record, write ``record_sim.json``, print a summary."""
    from frtc_data.errors import FrtcUserError
    from frtc_data.sim.env import SimConfig
    from frtc_data.sim.record import SUMMARY_FILE, record_run, teleop_driver
    from frtc_data.sim.scenes import scene_variant

    if args.episodes < 1:
        raise FrtcUserError(f"--episodes must be at least 1, got {args.episodes}")
    if args.workers < 1:
        raise FrtcUserError(f"--workers must be at least 1, got {args.workers}")
    physics_hz = SimConfig.physics_hz
    if args.fps > 0 and physics_hz % args.fps:
        rates = ", ".join(str(r) for r in range(1, physics_hz + 1) if physics_hz % r == 0)
        raise FrtcUserError(
            f"--fps {args.fps} does not divide the simulator's {physics_hz} Hz physics rate: "
            f"choose one of {rates}"
        )
    variant = scene_variant(args.scene)
    config = SimConfig(
        fps=args.fps, image_size=(args.size[0], args.size[1]), **variant.sim_options()
    )
    started = time.perf_counter()
    records = record_run(
        args.output,
        args.episodes,
        fmt=args.format,
        seed=args.seed,
        config=config,
        workers=args.workers,
        overwrite=args.overwrite,
        progress=not args.quiet,
        driver=functools.partial(teleop_driver, operator=args.operator),
        notes={"operator": args.operator, "scene": variant.name, "preset": variant.preset},
    )
    if not args.quiet:
        seconds = time.perf_counter() - started
        frames = sum(r.frames for r in records)
        ok = sum(r.success for r in records)
        print(
            f"recorded {len(records)} episodes ({frames} frames, {args.format}) to {args.output} "
            f"in {seconds:.1f} s; teleop succeeded in {ok}/{len(records)}; see "
            f"{args.output / SUMMARY_FILE}"
        )
        print(f"next: {convert_hint(args.output, variant.preset, args.fps)}")
    return 0


def convert_hint(output: Path, preset: str, fps: int) -> str:
    """The command that converts the recordings; at another fps than the preset's 30 one
    that lays ``fps: <rate>`` over it (else the dataset is resampled to 30 fps and does not
    replay)."""
    convert = f"frtc-data convert {output}/episode_* --preset {preset} --output data/sim"
    if fps == 30:
        return convert
    return f"printf 'fps: {fps}\\n' > fps{fps}.yaml && {convert} --mapping fps{fps}.yaml"
