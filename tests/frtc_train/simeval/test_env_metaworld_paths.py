"""``record-rollouts --env`` and ``evaluate-policy --env`` on MetaWorld tasks beyond push-v3.

Tiny untrained demo policies (tests/fixtures/validation_factory.py) on MetaWorld's cameras,
episodes cut to a few steps with ``max_seconds``. Needs ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_train.policies.demo_policy.model import save_demo_policy
from tests.fixtures.validation_factory import FRAME, tiny_policy_net

pytestmark = pytest.mark.integration
CAMERA = "observation.images.corner2"


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("metaworld")
    root = tmp_path_factory.mktemp("mw-policy")
    return save_demo_policy(tiny_policy_net(8, cameras=[CAMERA]), root / "policy")


def test_record_rollouts_renders_at_the_policys_frame_size(
    policy_dir: Path, tmp_path: Path
) -> None:
    """Without --size the frames are the policy's training frames (32x32 here), as validate and
    evaluate-policy render them; they used to be 64x64 whatever the policy was trained on."""
    from frtc_train.cli.main import main

    out = tmp_path / "rollouts"
    argv = ["record-rollouts", str(policy_dir), "--env", "metaworld:reach-v3", "--episodes", "1"]
    argv += ["--execute", "4", "--delays", "1", "4", "--max-seconds", "0.05", "--quiet"]
    assert main([*argv, "--output", str(out)]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"][CAMERA]["shape"] == [*FRAME, 3]


def test_record_rollouts_stores_the_executed_actions(tmp_path: Path) -> None:
    """A policy whose chunks leave MetaWorld's action space ([-1, 1]): the dataset holds what
    the env executed (clipped, as record-env stores it), and replaying it from the episode's
    reset reaches the recorded states. The raw chunk values (about 2.6) used to be stored."""
    import numpy as np
    import pandas as pd
    import torch

    from frtc_data.envs import make_env
    from frtc_train.simeval.env_rollouts import record_env_rollouts
    from frtc_train.simeval.sync_eval import evaluation_scene

    net = tiny_policy_net(8, cameras=[CAMERA])
    stats = net.stats()
    stats["flow_mean"] = torch.full_like(stats["flow_mean"], 2.0)  # actions = state + 2
    net.set_stats(stats)
    policy = save_demo_policy(net, tmp_path / "policy")
    out, env = tmp_path / "rollouts", "metaworld:drawer-close-v3"
    summary = record_env_rollouts(
        policy, out, 1, env=env, execute=4, delays=(2, 2), seed=3, max_seconds=0.1
    )
    rows = pd.concat(pd.read_parquet(p) for p in sorted((out / "data").rglob("*.parquet")))
    actions = np.stack(rows["action"].to_numpy())
    states = np.stack(rows["observation.state"].to_numpy())
    assert summary["frames"] == len(actions) == 8
    assert np.abs(actions).max() <= 1.0 and (actions == 1.0).any()
    with make_env(env, render=False) as replay:
        obs = replay.reset(seed=evaluation_scene(3, 0))
        for t, action in enumerate(actions):
            np.testing.assert_allclose(obs.state, states[t], atol=1e-6)
            obs = replay.step(action)
