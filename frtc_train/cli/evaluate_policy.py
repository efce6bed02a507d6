"""``frtc-train evaluate-policy CHECKPOINT``: closed-loop synchronous success rate in the scene."""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from frtc_data.cli.runner import seed_arg
from frtc_train.cli.scene_options import add_scene_options, check_env_options
from frtc_train.recipe.validate_section import (
    EPISODE_SECONDS,
    EVALUATION_SEED,
    JPEG_QUALITY,
    ValidateConfig,
)

if TYPE_CHECKING:
    from frtc_train.simeval.validation import ValidationSettings

HELP = "closed-loop synchronous success rate of a frozen policy in the MuJoCo scene"
EXAMPLE = "frtc-train evaluate-policy outputs/demo_policy/model --episodes 50 --workers 2"
DEFAULT_SEED = EVALUATION_SEED  # differs from record-sim's default 0: not the training scenes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """CHECKPOINT, episodes, workers, seed, execution and scene options."""
    parser.add_argument("checkpoint", type=Path, help="policy checkpoint folder")
    parser.add_argument("--backend", default="demo", help="policy backend (demo)")
    parser.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE",
        help="policy option (VALUE parsed as JSON), as validate takes it, e.g. "
        "--option vlm=ckpt/SmolVLM2-500M --option tokenizer=ckpt/paligemma --option dtype=bfloat16",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, default=50, help="episodes to run (50)")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (1)")
    parser.add_argument(
        "--batch", type=int, default=ValidateConfig().batch, metavar="N",
        help=f"episodes run side by side in a process, their policy calls batched "
        f"({ValidateConfig().batch}, as validate)",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=seed_arg, default=DEFAULT_SEED, help=f"scene seed ({DEFAULT_SEED})"
    )
    parser.add_argument("--execute", type=int, default=8, help="actions executed per chunk (8)")
    parser.add_argument(
        "--delay", type=int, default=0, help="inference steps the robot holds per chunk (0)"
    )
    parser.add_argument("--steps", type=int, default=None, help="Euler steps (policy default)")
    parser.add_argument(
        "--max-seconds", type=float, default=EPISODE_SECONDS,
        help=f"episode time-out ({EPISODE_SECONDS:g})",
    )  # fmt: skip
    parser.add_argument(
        "--size", type=int, nargs=2, default=None, metavar=("H", "W"),
        help="camera size (default: the policy's training frames)",
    )  # fmt: skip
    parser.add_argument(
        "--jpeg-quality", type=int, default=None,
        help=f"observe through a JPEG round trip like the recordings ({JPEG_QUALITY}; 0: raw; "
        "built-in scene only)",
    )  # fmt: skip
    add_scene_options(
        parser,
        "an env by name through LeRobot's env config (e.g. metaworld:push-v3) instead of the "
        "built-in scene (runs validate's sync mode there)",
    )
    parser.add_argument(
        "--task", default=None,
        help="language instruction sent with every chunk (default: the scene's preset task; "
        "with --env, the env's own, e.g. LeRobot's MetaWorld task description), as validate",
    )  # fmt: skip
    parser.add_argument("--report", type=Path, default=None, help="write per-episode JSON here")
    parser.add_argument("--quiet", action="store_true", help="only the summary line")


def validation_settings(
    args: argparse.Namespace, policy: Any, options: dict[str, Any] | None = None
) -> ValidationSettings:
    """Validate's ``sync`` mode at ``--delay`` (observe, hold ``d`` steps, execute ``K``) in the
    built-in scene or ``--env``: the same episodes, side by side, and the same instruction
    (``--task``, else the scene's preset task or the env's own) as ``validate --modes sync``;
    ``options`` are the policy's builder options (``--option``), which worker processes load
    it with."""
    from frtc_train.simeval.sync_eval import resolve_scene
    from frtc_train.simeval.validation import ValidationSettings

    described = _settings(args, policy)
    size = described["image_size"] if args.env else described["sim"]["image_size"]
    settings = ValidationSettings(
        policy_backend=args.backend, policy_dir=str(args.checkpoint), adapter_dir=None,
        policy_options=dict(options or {}),
        modes=["sync"], delays=[args.delay], episodes=args.episodes, execute=args.execute,
        seed=args.seed, steps=args.steps, max_seconds=args.max_seconds,
        image_size=[int(size[0]), int(size[1])],
        jpeg_quality=None if args.env else described["sim"]["jpeg_quality"],
        measure_errors=False, env=args.env, batch=args.batch,
        scene="push" if args.env else resolve_scene(policy, args.scene).name,
    )  # fmt: skip
    settings.use_task(args.task)
    return settings


def _settings(args: argparse.Namespace, policy: Any) -> dict[str, Any]:
    """The options as the report's summary records them (checked: one line on a bad one)."""
    from frtc_data.errors import FrtcUserError
    from frtc_train.simeval.sync_eval import RolloutConfig, resolve_scene

    frame_size = getattr(policy, "frame_size", None)
    if args.episodes < 1 or args.workers < 1:
        raise FrtcUserError("--episodes and --workers must be at least 1")
    check_env_options(args)
    rollout = RolloutConfig(execute=args.execute, delay=args.delay, max_seconds=args.max_seconds)
    size = tuple(args.size or frame_size or (96, 96))
    quality = (JPEG_QUALITY if args.jpeg_quality is None else args.jpeg_quality) or None
    common = {"seed": args.seed, "steps": args.steps, "rollout": asdict(rollout)}
    if args.env:
        size = tuple(args.size or frame_size or (64, 64))
        return {**common, "env": args.env, "image_size": list(size)}
    options = resolve_scene(policy, args.scene).sim_options()
    sim = {"image_size": size, "jpeg_quality": quality, **options}
    return {**common, "sim": sim}


def run(args: argparse.Namespace) -> int:
    """Run the episodes (optionally in worker processes), print per-episode lines and a summary."""
    from frtc_data.cli.report_files import check_report_path, write_report_json
    from frtc_train.cli.validate import policy_options
    from frtc_train.policies.base import build_policy
    from frtc_train.simeval.envs import check_policy_rate
    from frtc_train.simeval.sync_eval import wilson_interval
    from frtc_train.simeval.validation import run_validation

    check_env_options(args)  # before the policy loads
    if args.report is not None:
        check_report_path(args.report, example="eval.json")
    options = policy_options(args, None, args.backend)  # --option KEY=VALUE (no run folder)
    policy = build_policy(args.backend, str(args.checkpoint), **options)
    described = _settings(args, policy)
    validation = validation_settings(args, policy, options)
    check_policy_rate(policy, validation)
    described["task"] = validation.task  # the instruction every chunk carried
    described["policy_options"] = options  # what the policy was built with
    models: tuple[Any, dict[str, Any]] | None = (policy, {}) if args.workers == 1 else None
    started = time.perf_counter()
    rows = run_validation(validation, workers=args.workers, models=models)["episodes"]
    rows.sort(key=lambda r: r["index"])
    wall = time.perf_counter() - started
    if not args.quiet:
        for r in rows:
            verdict = f"success at step {r['success_step']}" if r["success"] else "failed"
            print(f"episode {r['index']}: {verdict}, {r['steps']} steps, {r['chunks']} chunks, "
                  f"{100 * r['final_distance']:.1f} cm from the goal")  # fmt: skip
    wins = sum(r["success"] for r in rows)
    low, high = wilson_interval(wins, len(rows))
    times = [r["success_step"] for r in rows if r["success"]]
    mean_steps = sum(times) / len(times) if times else None  # JSON null, not NaN
    summary = {
        "checkpoint": str(args.checkpoint), "mode": "sync", "episodes": len(rows),
        "successes": wins, "success_rate": wins / len(rows), "ci95": [low, high],
        "mean_success_step": mean_steps, "wall_s": wall, **described,
    }  # fmt: skip
    steps = "no success" if mean_steps is None else f"mean steps to success {mean_steps:.0f}"
    print(
        f"sync success {wins}/{len(rows)} = {100 * wins / len(rows):.1f} % "
        f"(95 % CI {100 * low:.1f}-{100 * high:.1f} %), {steps}, "
        f"K={args.execute}, d={args.delay}, seed {args.seed}, {wall:.0f} s"
    )
    if args.report is not None:
        report = {"summary": summary, "episodes": rows}
        write_report_json(args.report, report, indent=1, done="the results are printed above")
    return 0
