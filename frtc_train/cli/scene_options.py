"""The ``--scene`` / ``--env`` pair every simulated verb takes (validate, evaluate-policy,
record-rollouts): the built-in scene variant, or an environment by name instead."""

from __future__ import annotations

import argparse


def add_scene_options(parser: argparse.ArgumentParser, env_help: str) -> None:
    """``--scene NAME`` (default: the policy's training scene) and ``--env SUITE:TASK``."""
    parser.add_argument(
        "--scene", default=None,
        help="built-in scene: push, push-relative (default: the policy's training scene)",
    )  # fmt: skip
    parser.add_argument("--env", default=None, metavar="SUITE:TASK", help=env_help)
