"""The robot-loop snippet of docs/validation.md, run as written against a stand-in robot."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.runtime.futurertc import FutureRTCRuntime
from tests.fixtures.validation_factory import CAMERAS, identity_adapter, tiny_policy

DOC = Path(__file__).resolve().parents[3] / "docs" / "validation.md"
K, D = 4, 2


class StopError(Exception):
    """Ends the snippet's endless loop after enough steps."""


class StandInRobot:
    """Observations of LeRobot's layout; ``send_action`` records and stops after ``steps``."""

    def __init__(self, steps: int, bad_after: int | None = None) -> None:
        self.steps, self.bad_after, self.sent, self.observed = steps, bad_after, [], 0

    def get_observation(self) -> dict[str, Any]:
        self.observed += 1
        rng = np.random.default_rng(self.observed)
        obs: dict[str, Any] = {
            f"observation.images.{c.split('.')[-1]}": rng.integers(0, 255, (32, 32, 3), np.uint8)
            for c in CAMERAS
        }
        state = np.array([-1.1, 2.3, 0.07, 0.0])
        if self.bad_after is not None and self.observed > self.bad_after:
            state[0] = np.nan  # a sensor dropout: the runtime refuses the chunk
        obs["observation.state"] = state
        return obs

    def send_action(self, action: np.ndarray) -> None:
        self.sent.append(np.array(action))
        if len(self.sent) >= self.steps:
            raise StopError


def _snippet() -> dict[str, Any]:
    """The ``python`` block of "From a robot loop", executed; its functions by name."""
    text = DOC.read_text()
    section = text[text.index("### From a robot loop") :]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    assert code is not None
    namespace: dict[str, Any] = {}
    exec(compile(code.group(1), str(DOC), "exec"), namespace)
    return namespace


def _runtime() -> FutureRTCRuntime:
    return FutureRTCRuntime(
        tiny_policy(12), identity_adapter(), execute=K, delay=D, mode="futurertc"
    )


def test_the_loop_executes_each_chunk_from_execution_time() -> None:
    robot = StandInRobot(steps=5 * K)
    with pytest.raises(StopError):
        _snippet()["control_loop"](robot, _runtime(), fps=1000)
    assert len(robot.sent) == 5 * K and all(np.isfinite(a).all() for a in robot.sent)
    assert robot.observed >= 4  # the first, then one capture per chunk


def test_a_chunk_that_fails_stops_the_loop_with_its_error() -> None:
    """A refused chunk ends the loop with the runtime's error at the switch; the previous
    chunk is not executed again (it was, silently, when the thread swallowed the error)."""
    robot = StandInRobot(steps=50 * K, bad_after=2)
    with pytest.raises(FrtcUserError, match="non-finite"):
        _snippet()["control_loop"](robot, _runtime(), fps=1000)
    assert len(robot.sent) < 4 * K
