"""When a chunk reaches LeRobot's client: between the actions of steps ``g + d - 1`` and ``g + d``.

LeRobot 0.6.1's ``RobotClient`` runs a chunk the moment it arrives (one queued action per
control step) and drops the actions still queued from the previous one. A chunk for
``g + d, ...`` that arrived as soon as it was computed ran right after the observation of
step ``g``: the robot skipped the committed actions the chunk was computed after.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from tests.fixtures.serving_robot import connected, drive_robot_client, raw_observation, serving

pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("clock", ["synced", "another_clock"])
def test_a_chunk_leaves_when_it_is_due_not_when_it_is_computed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, clock: str
) -> None:
    """The client's timestamp is its capture time (time.time()); a client clock an hour off
    counts the arrival as the capture. Either way the chunk is not there before step g+d-1."""
    monkeypatch.chdir(tmp_path)  # LeRobot's server logs into ./logs
    d = 2
    with serving(obs_queue_timeout=5.0, delay=d) as (servicer, address), connected(address) as c:
        c.send(raw_observation(), timestep=0)
        c.actions()  # the first chunk warms the policy up
        # dt = 1 s: aimed 1.5 s after the capture, the chunk is due within 3 s, so a server
        # or test descheduled for a second or more still meets the bounds below
        monkeypatch.setattr(servicer.config, "fps", 1)
        dt = servicer.config.environment_dt
        sent = time.time()
        stamp = sent if clock == "synced" else sent - 3600.0
        c.send(raw_observation(1), timestep=3, timestamp=stamp)
        chunk = c.actions()
        arrived = time.time()
    assert [a.get_timestep() for a in chunk][:1] == [3 + d]
    assert arrived - sent >= (d - 1) * dt, "the chunk arrived before step g + d - 1 ran"
    if clock == "synced":
        assert arrived - sent < (d + 1) * dt, "the chunk arrived long after it was due"


@pytest.mark.integration
def test_lerobots_robot_client_runs_each_chunk_d_steps_after_its_observation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """LeRobot's own RobotClient on the loopback robot, d = 4 at 10 fps: the action for step
    g + d runs at least d - 1 steps after the observation of step g was taken (it ran one step
    after it, so the robot skipped the committed actions).

    The server counts the time an observation took to arrive as the time its chunk takes back:
    a test process descheduled while an observation is on its way makes that chunk early (at
    30 fps a 50 ms stall could make it run a step too soon; at 10 fps it takes 150 ms)."""
    monkeypatch.chdir(tmp_path)  # LeRobot's client and server log into ./logs
    from lerobot.async_inference.robot_client import RobotClient

    from tests.fixtures.loopbackrobot import LoopbackRobotConfig

    ran: dict[int, float] = {}  # step -> when the robot ran its action
    act = RobotClient.control_loop_action

    def running(self: Any, verbose: bool = False) -> Any:
        done = act(self, verbose)
        ran.setdefault(self.latest_action, time.time())
        return done

    monkeypatch.setattr(RobotClient, "control_loop_action", running)
    d, fps = 4, 10
    dt = 1 / fps
    chunks: list[tuple[float, int]] = []  # (capture time of the observation, first step)
    with serving(obs_queue_timeout=1.0, delay=d) as (servicer, address):
        predict = servicer._predict_action_chunk

        def predicting(observation: Any) -> Any:
            chunk = predict(observation)
            chunks.append((observation.get_timestamp(), chunk[0].get_timestep()))
            return chunk

        servicer._predict_action_chunk = predicting
        monkeypatch.setattr(servicer.config, "fps", fps)
        robot = LoopbackRobotConfig(calibration_dir=tmp_path / "calibration")
        drive_robot_client(int(address.rsplit(":", 1)[1]), robot, executed=48, fps=fps)
    after = [ran[first] - captured for captured, first in chunks[1:] if first in ran]
    assert len(after) >= 3, f"only {len(after)} chunks ran: {chunks}"
    assert min(after) >= (d - 1) * dt, f"a chunk ran {min(after) / dt:.1f} steps after its obs"
