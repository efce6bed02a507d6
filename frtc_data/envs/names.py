"""Environments by name: ``SUITE:TASK`` (``metaworld:push-v3``, ``libero:libero_spatial``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from frtc_data.errors import FrtcUserError, closest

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
    """``"metaworld:push-v3"`` -> ``EnvSpec("metaworld", "push-v3")``.

    A MetaWorld task is checked here too (so a misspelt name fails before anything loads), and
    a LIBERO name is refused here with what it needs (:func:`frtc_data.envs.libero.check_libero`);
    every mistake is a one-line :class:`FrtcUserError` with the nearest valid names.
    """
    suite, sep, task = (part.strip() for part in str(name).strip().partition(":"))
    if not sep or not task or suite not in ENV_SUITES:
        raise FrtcUserError(
            f"--env {name!r} is not SUITE:TASK with SUITE one of {', '.join(ENV_SUITES)}"
            f"{_suite_hint(suite, sep, task)}"
        )
    if suite == "metaworld":
        from frtc_data.envs.metaworld import check_task

        check_task(task)
    else:
        from frtc_data.envs.libero import check_libero

        check_libero(task)
    return EnvSpec(suite, task)


def _suite_hint(suite: str, sep: str, task: str) -> str:
    """ " (did you mean metaworld:push-v3?)" for a misspelt suite or LeRobot's
    ``metaworld-push-v3`` spelling; the generic example otherwise."""
    if not sep:
        head, dash, rest = suite.partition("-")
        if dash and head.lower() in ENV_SUITES and rest:
            return f" (did you mean {head.lower()}:{rest}?)"
    found = closest(suite.lower(), ENV_SUITES, n=1) if suite else []
    if found and task:
        return f" (did you mean {found[0]}:{task}?)"
    return " (e.g. metaworld:push-v3)"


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
