"""``frtc-data record-env``: scripted-expert episodes of a named env as a LeRobot v3 dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from frtc_data.cli.runner import seed_arg

HELP = "record scripted-expert episodes of an env by name (metaworld:TASK) as a LeRobot dataset"
EXAMPLE = (
    "frtc-data record-env --env metaworld:push-v3 --episodes 50 --output data/mw-push "
    "--size 64 64 --workers 2"
)
SUMMARY_FILE = "record_env.json"  # written next to the dataset: <output>.record_env.json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the verb's arguments."""
    parser.add_argument("--env", required=True, help="SUITE:TASK, e.g. metaworld:push-v3")
    parser.add_argument("--episodes", type=int, required=True, help="expert episodes to run")
    parser.add_argument("--output", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--seed", type=seed_arg, default=0, help="episode i resets with seed + i")
    parser.add_argument(
        "--size", type=int, nargs=2, default=(64, 64), metavar=("H", "W"), help="camera size"
    )
    parser.add_argument("--cameras", nargs="+", default=["corner2"], help="cameras (corner2)")
    parser.add_argument(
        "--lerobot-keys", action="store_true",
        help="write corner2 as observation.image, the key of LeRobot's MetaWorld datasets and of "
        "the checkpoints fine-tuned on them (default: observation.images.corner2)",
    )  # fmt: skip
    parser.add_argument(
        "--noise", type=float, default=0.0, help="std of noise added to the expert's actions"
    )
    parser.add_argument("--workers", type=int, default=1, help="episodes run in parallel")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument("--quiet", action="store_true", help="no progress or summary")


def run(args: argparse.Namespace) -> int:
    """Record, write the summary next to the dataset, print it."""
    from frtc_data.envs.record import ExpertRecording, record_expert_dataset
    from frtc_data.workers import sigterm_interrupts

    spec = ExpertRecording(
        env=args.env, episodes=args.episodes, seed=args.seed,
        image_size=(args.size[0], args.size[1]), cameras=tuple(args.cameras), noise=args.noise,
        lerobot_keys=args.lerobot_keys,
    )  # fmt: skip

    def progress(done: int, total: int) -> None:
        print(f"\repisodes {done}/{total}", end="\n" if done == total else "", flush=True)

    with sigterm_interrupts():  # kill or a scheduler: the workers end, no partial dataset stays
        summary = record_expert_dataset(
            spec, args.output, workers=args.workers, overwrite=args.overwrite,
            progress=None if args.quiet else progress,
        )  # fmt: skip
    path = summary_path(args.output)
    path.write_text(json.dumps(summary, indent=2) + "\n")
    if not args.quiet:
        print(
            f"kept {summary['episodes_kept']}/{summary['episodes_run']} successful episodes "
            f"({summary['frames']} frames, mean {summary['mean_length']:.0f} steps) in "
            f"{summary['seconds']:.0f} s: physics {summary['physics_ms_per_step']:.1f} ms/step, "
            f"render {summary['render_ms_per_frame']:.0f} ms/frame; see {path}"
        )
    return 0


def summary_path(output: Path) -> Path:
    """Where the summary of the dataset ``output`` goes (beside it, not inside it)."""
    output = Path(output)
    return output.parent / f"{output.name}.{SUMMARY_FILE}"
