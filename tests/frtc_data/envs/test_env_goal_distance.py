"""The distance to the goal that ``validate`` and ``evaluate-policy`` report for a MetaWorld task
(each episode's ``final_distance``) measures what the task moves: it shrinks to MetaWorld's
success radius when the scripted expert succeeds."""

from __future__ import annotations

import pytest

from frtc_data.envs import make_env
from frtc_train.simeval.envs import NamedEnvironment

pytestmark = pytest.mark.integration


def _expert_episode(task: str) -> tuple[float, float]:
    """The reported distance at reset and at the expert's success step."""
    pytest.importorskip("metaworld")
    inner = make_env(f"metaworld:{task}", render=False)
    env = NamedEnvironment(inner)
    try:
        obs, expert = env.reset(seed=0), inner.expert()
        start = env.goal_distance()
        while not obs.success and obs.step < inner.config.episode_length:
            obs = env.step(inner.expert_action(expert))
        assert obs.success
        return start, env.goal_distance()
    finally:
        env.close()


@pytest.mark.parametrize(
    ("task", "radius"), [("reach-v3", 0.05), ("button-press-topdown-v3", 0.024)]
)  # MetaWorld's success radii (sawyer_reach_v3.py, sawyer_button_press_topdown_v3.py)
def test_the_goal_distance_closes_when_the_task_succeeds(task: str, radius: float) -> None:
    """reach-v3: the hand reaches the goal (its puck never moves, and was reported 22 cm off
    after a success); button-press-topdown-v3: the button sits above its goal (the table-plane
    distance read 0 before it was pressed)."""
    start, end = _expert_episode(task)
    assert start > 2 * radius
    assert end <= radius
