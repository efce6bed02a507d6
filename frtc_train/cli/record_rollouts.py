"""``frtc-train record-rollouts POLICY``: record the policy's own asynchronous rollouts."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from frtc_data.cli.runner import seed_arg
from frtc_train.cli.scene_options import add_scene_options, check_env_options

HELP = "record the frozen policy's asynchronous rollouts in MuJoCo, laid out like record-sim"
EXAMPLE = (
    "frtc-train record-rollouts outputs/demo/policy/model --episodes 100 --output "
    "outputs/rollouts --workers 2"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """POLICY, episodes, output, delays, execution and recording options."""
    parser.add_argument("policy", type=Path, help="frozen policy checkpoint folder")
    parser.add_argument("--episodes", type=int, required=True, help="episodes to record")
    parser.add_argument("--output", type=Path, required=True, help="output folder")
    parser.add_argument("--backend", default="demo", help="policy backend (demo)")
    parser.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE",
        help="with --env: policy option (VALUE parsed as JSON), as validate takes it, e.g. "
        "--option vlm=ckpt/SmolVLM2-500M --option tokenizer=ckpt/paligemma --option dtype=bfloat16",
    )  # fmt: skip
    parser.add_argument(
        "--adapter", type=Path, default=None, metavar="DIR",
        help="run the policy on this adapter's predictions (futurertc mode; the adapter folder or "
        "its training run) instead of the stale observation, so the adapter's next round trains "
        "on its own rollouts",
    )  # fmt: skip
    parser.add_argument("--execute", type=int, default=8, help="actions K executed per chunk (8)")
    parser.add_argument(
        "--delays", type=int, nargs=2, default=[1, 8], metavar=("D_MIN", "D_MAX"),
        help="inference delay d drawn per chunk from [D_MIN, D_MAX] (1 8; D_MAX <= K)",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=seed_arg, default=1, help="scene seed (1; record-sim's teleop scenes use 0)"
    )
    parser.add_argument(
        "--size", type=int, nargs=2, default=None, metavar=("H", "W"),
        help="camera size (default: the policy's training frames, as validate; 64 64 for a "
        "policy that records none)",
    )  # fmt: skip
    add_scene_options(
        parser,
        "record in an env by name (e.g. metaworld:push-v3) as a LeRobot dataset at --output "
        "(one delay per episode; one process)",
    )
    parser.add_argument(
        "--max-seconds", type=float, default=15.0,
        help="with --env: episode time-out, at most the env's episode limit (15)",
    )  # fmt: skip
    parser.add_argument(
        "--format", default=None, help="recording format in the built-in scene (mcap)"
    )
    parser.add_argument(
        "--workers", type=int, default=None,
        help="parallel processes in the built-in scene (1; --env records in one)",
    )  # fmt: skip
    parser.add_argument("--overwrite", action="store_true", help="replace earlier recordings")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Record, then print one summary line."""
    from frtc_data.errors import FrtcUserError
    from frtc_train.cli.validate import resolve_adapter
    from frtc_train.simeval.recording import record_rollouts

    if args.episodes < 1 or (args.workers is not None and args.workers < 1):
        raise FrtcUserError("--episodes and --workers must be at least 1")
    if args.env:
        check_env_options(args)
        if args.format is not None or (args.workers or 1) > 1:
            raise FrtcUserError(
                "--format and --workers apply to the built-in scene's recordings; with --env "
                "the rollouts are one LeRobot dataset written by one process: drop them"
            )
        if args.adapter is not None:
            raise FrtcUserError(
                "--adapter runs in the built-in scene only; drop --env, or record the env's "
                "rollouts without an adapter"
            )
        return _run_env(args)
    if args.option:
        raise FrtcUserError(
            "--option applies with --env (the built-in scene records the demo policy); drop it"
        )
    adapter = None if args.adapter is None else resolve_adapter(args.adapter)[0]
    records = record_rollouts(
        args.policy, args.output, args.episodes, backend=args.backend, execute=args.execute,
        delays=(args.delays[0], args.delays[1]), seed=args.seed,
        image_size=None if args.size is None else (args.size[0], args.size[1]),
        scene=args.scene, fmt=args.format or "mcap",
        workers=args.workers or 1, overwrite=args.overwrite, progress=not args.quiet,
        adapter_dir=adapter,
    )  # fmt: skip
    wins = sum(r.success for r in records)
    frames = sum(r.frames for r in records)
    print(
        f"recorded {len(records)} policy rollouts ({frames} frames) to {args.output}; "
        f"the policy succeeded in {wins}/{len(records)}; convert them with "
        f"frtc-data convert {args.output}/episode_* --preset {_recorded_preset(args.output)}"
    )
    return 0


def _recorded_preset(output: Path) -> str:
    """The mapping preset of the scene the rollouts were recorded in (its summary says)."""
    from frtc_data.sim.record import SUMMARY_FILE

    return str(json.loads((output / SUMMARY_FILE).read_text()).get("preset") or "frtc-sim")


def _run_env(args: argparse.Namespace) -> int:
    """``--env``: the rollouts as a LeRobot dataset (frtc_train.simeval.env_rollouts), the
    policy built with ``--option KEY=VALUE`` (as ``validate`` builds it)."""
    from frtc_train.cli.validate import policy_options
    from frtc_train.simeval.env_rollouts import record_env_rollouts

    summary = record_env_rollouts(
        args.policy, args.output, args.episodes, env=args.env, backend=args.backend,
        execute=args.execute, delays=(args.delays[0], args.delays[1]), seed=args.seed,
        image_size=None if args.size is None else (args.size[0], args.size[1]),
        max_seconds=args.max_seconds, overwrite=args.overwrite,
        policy_options=policy_options(args, None, args.backend),
    )  # fmt: skip
    options = summary["policy_options"]
    built = f" (policy options {json.dumps(options)})" if options else ""
    print(
        f"recorded {summary['episodes']} policy rollouts ({summary['frames']} frames) in "
        f"{args.env} to the dataset {args.output}{built}; the policy succeeded in "
        f"{summary['successes']}/{summary['episodes']}; cache it with frtc-data cache-latents"
    )
    return 0
