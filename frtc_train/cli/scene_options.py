"""The ``--scene`` / ``--env`` pair every simulated verb takes (validate, evaluate-policy,
record-rollouts): the built-in scene variant, or an environment by name instead."""

from __future__ import annotations

import argparse

from frtc_data.errors import FrtcUserError

# frtc_data.sim.scenes.SCENES, spelled out: importing it loads MuJoCo, too slow for --help
SCENE_NAMES = ("push", "push-relative", "push-slide")


def add_scene_options(parser: argparse.ArgumentParser, env_help: str) -> None:
    """``--scene NAME`` (default: the policy's training scene) and ``--env SUITE:TASK``."""
    parser.add_argument(
        "--scene", default=None,
        help=f"built-in scene: {', '.join(SCENE_NAMES)} (default: the policy's training scene)",
    )  # fmt: skip
    parser.add_argument("--env", default=None, metavar="SUITE:TASK", help=env_help)


def check_env_options(args: argparse.Namespace) -> None:
    """Refuse the built-in scene's options next to ``--env`` (they were silently ignored):
    ``--scene`` picks the built-in scene, ``--jpeg-quality`` applies to its frames only."""
    if not args.env:
        return
    given = [
        f"--{name.replace('_', '-')}" for name in ("scene", "jpeg_quality")
        if getattr(args, name, None) is not None
    ]  # fmt: skip
    if given:
        named = " and ".join(given)
        what = "are options" if len(given) > 1 else "is an option"
        raise FrtcUserError(
            f"{named} {what} of the built-in scene, and --env {args.env} runs an env by name "
            f"instead (its frames are observed as rendered): drop {named} or --env"
        )
