"""Environments by name: ``SUITE:TASK`` (``metaworld:push-v3``, ``libero:libero_spatial``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from frtc_data.errors import FrtcUserError

ENV_SUITES = ("metaworld", "libero")


@dataclass(frozen=True)
class EnvSpec:
    """A parsed environment name."""

    suite: str  # one of ENV_SUITES
    task: str  # the suite's task name (LeRobot's env config ``task``)

    @property
    def name(self) -> str:
        return f"{self.suite}:{self.task}"


def parse_env_name(name: str) -> EnvSpec:
    """``"metaworld:push-v3"`` -> ``EnvSpec("metaworld", "push-v3")`` (one-line error else)."""
    suite, sep, task = str(name).strip().partition(":")
    if not sep or not task or suite not in ENV_SUITES:
        raise FrtcUserError(
            f"--env {name!r} is not SUITE:TASK with SUITE one of {', '.join(ENV_SUITES)} "
            "(e.g. metaworld:push-v3)"
        )
    return EnvSpec(suite, task)


def make_env(
    name: str,
    *,
    image_size: tuple[int, int] = (64, 64),
    cameras: tuple[str, ...] | None = None,
    render: bool = True,
) -> Any:
    """Build the environment ``name`` with the frtc env interface (see :mod:`frtc_data.envs`).

    ``cameras`` None: the suite's default (MetaWorld: LeRobot's ``corner2``).
    """
    spec = parse_env_name(name)
    if spec.suite == "metaworld":
        from frtc_data.envs.metaworld import MetaWorldEnv, metaworld_config

        extra: dict[str, Any] = {} if cameras is None else {"cameras": tuple(cameras)}
        config = metaworld_config(spec.task, image_size=tuple(image_size), render=render, **extra)
        return MetaWorldEnv(config)
    from frtc_data.envs.libero import make_libero_env

    return make_libero_env(spec.task, image_size=image_size, cameras=cameras, render=render)
