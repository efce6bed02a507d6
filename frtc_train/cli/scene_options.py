"""The ``--scene`` / ``--env`` pair every simulated verb takes (validate, evaluate-policy,
record-rollouts): the built-in scene variant, or an environment by name instead."""

from __future__ import annotations

import argparse

# frtc_data.sim.scenes.SCENES, spelled out: importing it loads MuJoCo, too slow for --help
SCENE_NAMES = ("push", "push-relative", "push-slide")


def add_scene_options(parser: argparse.ArgumentParser, env_help: str) -> None:
    """``--scene NAME`` (default: the policy's training scene) and ``--env SUITE:TASK``."""
    parser.add_argument(
        "--scene", default=None,
        help=f"built-in scene: {', '.join(SCENE_NAMES)} (default: the policy's training scene)",
    )  # fmt: skip
    parser.add_argument("--env", default=None, metavar="SUITE:TASK", help=env_help)
