"""LIBERO by name (``libero:libero_spatial``): refused in frtc's environment, with the reason.

LeRobot 0.6.1's LIBERO integration needs ``hf-libero`` 0.1.x, which pins robosuite 1.4 and
``mujoco<3.4``; frtc pins ``mujoco==4.0.1`` (its scene and the MetaWorld fix are tested on it),
so both cannot be installed in one environment (decision D-MW1). The asynchronous protocol for
a LIBERO-fine-tuned policy is in ``docs/metaworld.md`` ("LIBERO").
"""

from __future__ import annotations

from typing import Any, NoReturn

from frtc_data.errors import FrtcUserError, did_you_mean

LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")


def check_libero(task: str) -> NoReturn:
    """Always raises a one-line :class:`FrtcUserError`: a misspelt suite names the nearest one,
    a known suite says what LIBERO needs (it cannot run next to frtc's MuJoCo 4, see the module
    docstring). Called when the name is parsed, so every verb stops before any model loads."""
    suite = task.split("/")[0]
    if suite not in LIBERO_SUITES:
        raise FrtcUserError(
            f"unknown LIBERO suite {suite!r}{did_you_mean(suite.lower(), LIBERO_SUITES)}; "
            f"LeRobot's are {', '.join(LIBERO_SUITES)}"
        )
    raise FrtcUserError(
        f"--env libero:{task} needs LeRobot's LIBERO extra (hf-libero: robosuite 1.4, "
        "mujoco<3.4), which cannot be installed next to frtc's mujoco 4.0.1; see "
        "docs/metaworld.md (LIBERO) for running the protocol with lerobot-eval"
    )


def make_libero_env(
    task: str, *, image_size: tuple[int, int], cameras: tuple[str, ...] | None, render: bool
) -> Any:
    """Always raises (:func:`check_libero`)."""
    del image_size, cameras, render
    check_libero(task)
