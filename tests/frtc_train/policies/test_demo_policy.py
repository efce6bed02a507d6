"""The demo policy: training steps, save/load, sampling, flow space, rollouts, evaluate-policy."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from frtc_data.encoders.demo import DemoEncoderConfig, load_demo_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.cli.main import main as frtc_train
from frtc_train.policies.base import build_policy
from frtc_train.policies.demo_policy.data import PolicyData, load_policy_data
from frtc_train.policies.demo_policy.model import (
    DemoPolicy,
    DemoPolicyConfig,
    DemoPolicyNet,
    load_demo_policy,
    save_demo_policy,
)
from frtc_train.policies.demo_policy.task import (
    PolicyModelConfig,
    PolicyTask,
    build_policy_net,
    chunk_indices,
    compute_stats,
    shift_images,
)
from frtc_train.simeval.sync_eval import wilson_interval
from frtc_train.trainer.split import split_episodes
from tests.fixtures.dataset_factory import make_lerobot_dataset

RECIPE = Path(__file__).resolve().parents[3] / "recipes" / "demo_policy.yaml"
SIM_CAMERAS = ["observation.images.scene", "observation.images.wrist"]
TINY_MODEL = PolicyModelConfig(
    chunk_size=4, image_size=[16, 16], grid=[4, 4], dim=8, widths=[8, 8], keypoints=4,
    pooled=4, context=16, hidden=32, depth=2, num_steps=4,
)  # fmt: skip
TINY_OVERRIDES = [
    "model.chunk_size=4", "model.image_size=[16,16]", "model.grid=[4,4]", "model.dim=8",
    "model.widths=[8,8]", "model.keypoints=4", "model.pooled=4", "model.context=16",
    "model.hidden=32", "model.depth=2", "model.num_steps=4", "data.aux=[]",
    "data.eval_episodes=1", "data.cameras=null", "device=cpu", "train.batch_size=8",
    "train.log_every=1", "train.checkpoint_every=2", "train.eval_every=2", "train.progress=false",
    "eval.batches=1", "eval.batch_size=4", "optim.warmup_steps=1",
]  # fmt: skip


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 episodes (12, 9, 15 frames) of a 24x24 camera, state and action of width 4."""
    root = tmp_path_factory.mktemp("demo-policy") / "ds"
    return make_lerobot_dataset(
        root, episode_lengths=(12, 9, 15), cameras={"scene": (24, 24)}, state_dim=4, action_dim=4
    )


@pytest.fixture(scope="module")
def tiny_data(tiny_dataset: Path) -> PolicyData:
    return load_policy_data(tiny_dataset)


def _task(data: PolicyData, seed: int = 0) -> PolicyTask:
    torch.manual_seed(seed)
    train, held = split_episodes(range(len(data.episode_start)), 1, "the dataset")
    frames, eval_frames = data.frames_of(train), data.frames_of(held)
    stats = compute_stats(data, frames, TINY_MODEL.chunk_size, TINY_MODEL.relative)
    net = build_policy_net(data, TINY_MODEL, stats)
    return PolicyTask(net, data, frames, eval_frames, batch_size=8, seed=seed, shift=1)


def _random_policy_net(cameras: list[str], seed: int = 0) -> DemoPolicyNet:
    """An untrained net for the sim's shapes (state/action 4) with non-trivial statistics."""
    torch.manual_seed(seed)
    encoder = DemoEncoderConfig(cameras=cameras, image_size=[16, 16], grid=[4, 4], dim=8,
                                widths=[8, 8])  # fmt: skip
    config = DemoPolicyConfig(state_dim=4, action_dim=4, chunk_size=6, keypoints=4, pooled=4,
                              context=16, hidden=32, depth=2, num_steps=5,
                              frame_size=[32, 32])  # fmt: skip
    stats = {
        "state_mean": torch.tensor([0.1, 0.2, 0.0, -0.1]),
        "state_std": torch.tensor([0.5, 0.6, 0.02, 0.9]),
        "flow_mean": torch.randn(6, 4) * 0.01,
        "flow_std": torch.rand(6, 4) * 0.1 + 0.05,
        "aux_mean": torch.zeros(0),
        "aux_std": torch.ones(0),
    }
    return DemoPolicyNet(encoder, config, stats)


def _inputs(policy: DemoPolicy, batch: int = 3, seed: int = 1) -> tuple:
    g = torch.Generator().manual_seed(seed)
    images = {c: torch.randint(0, 256, (batch, 32, 32, 3), generator=g, dtype=torch.uint8)
              for c in policy.cameras}  # fmt: skip
    state = torch.randn(batch, 4, generator=g) * 0.5
    noise = torch.randn(batch, policy.chunk_size, 4, generator=g)
    return policy.encode(images), state, noise


# -- data and batches ----------------------------------------------------------------------


def test_dataset_loads_into_memory(tiny_data: PolicyData) -> None:
    assert tiny_data.cameras == ["observation.images.scene"]
    assert tiny_data.num_frames == 36
    assert tiny_data.frames[tiny_data.cameras[0]].shape == (36, 24, 24, 3)
    assert tiny_data.episode_start.tolist() == [0, 12, 21]
    assert tiny_data.aux is None


def test_chunk_indices_repeat_the_last_action_past_the_episode_end(tiny_data: PolicyData) -> None:
    index = chunk_indices(tiny_data, np.array([0, 10, 20, 21]), 4)
    assert index.tolist() == [[0, 1, 2, 3], [10, 11, 11, 11], [20, 20, 20, 20], [21, 22, 23, 24]]


def test_shift_images_translates_with_replicated_edges() -> None:
    images = np.arange(2 * 3 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3, 3)
    out = shift_images(images, np.array([[1, 0], [0, -1]]))
    assert np.array_equal(out[0, 1:], images[0, :2]) and np.array_equal(out[0, 0], images[0, 0])
    assert np.array_equal(out[1, :, :2], images[1, :, 1:])
    assert np.array_equal(out[1, :, 2], images[1, :, 2])


def test_batches_are_a_pure_function_of_the_step(tiny_data: PolicyData) -> None:
    a, b = _task(tiny_data).batch(5), _task(tiny_data).batch(5)
    assert all(torch.equal(a[k], b[k]) for k in ("state", "chunk", "noise", "tau"))
    assert torch.equal(a["images"]["observation.images.scene"],
                       b["images"]["observation.images.scene"])  # fmt: skip
    assert not torch.equal(a["noise"], _task(tiny_data).batch(6)["noise"])


# -- training, save and load ---------------------------------------------------------------


def test_training_steps_lower_the_loss_and_round_trip_bit_exact(
    tiny_data: PolicyData, tmp_path: Path
) -> None:
    task = _task(tiny_data)
    net = task.net
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)
    fixed = task.batch(0)
    first = float(task.loss(net, fixed, 0)["loss"].detach())
    for step in range(30):
        optimizer.zero_grad()
        task.loss(net, fixed, step)["loss"].backward()
        optimizer.step()
    assert float(task.loss(net, fixed, 0)["loss"].detach()) < 0.7 * first
    task.export(tmp_path / "model")
    loaded = load_demo_policy(tmp_path / "model")
    for name, tensor in net.state_dict().items():
        assert torch.equal(tensor, loaded.net.state_dict()[name]), name
    for name, tensor in net.stats().items():
        assert torch.equal(tensor, loaded.net.stats()[name]), name
    frozen = DemoPolicy(net)
    images = {"observation.images.scene": fixed["images"]["observation.images.scene"]}
    state, noise = fixed["state"], fixed["noise"]
    a = frozen.sample(frozen.encode(images), state, noise, 4)
    b = loaded.sample(loaded.encode(images), state, noise, 4)
    assert torch.equal(a, b)
    # the encoder part of the folder is what cache-latents --encoder demo loads
    encoder = load_demo_encoder(tmp_path / "model")
    assert torch.equal(encoder(images["observation.images.scene"], "observation.images.scene"),
                       loaded.encode(images)["observation.images.scene"])  # fmt: skip


def test_recipe_trains_resumes_and_exports(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [str(RECIPE), f"data.dataset={tiny_dataset}", f"output_dir={out}", *TINY_OVERRIDES]
    assert frtc_train([*args, "train.steps=4", "train.stop_at=2"]) == 0
    assert frtc_train([*args, "train.steps=4"]) == 0
    rows = [json.loads(line) for line in (out / "train.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert all(np.isfinite(r["flow"]) for r in rows)
    evals = [json.loads(line) for line in (out / "eval.jsonl").read_text().splitlines()]
    assert {"flow", "chunk_mae", "first_action_mae"} <= set(evals[-1])
    policy = build_policy("demo", out / "model")
    assert policy.chunk_size == 4 and policy.cameras == ["observation.images.scene"]


def test_training_prints_no_numpy_float_limit_warnings(tiny_dataset: Path, tmp_path: Path) -> None:
    # the trainer flushes denormals to zero; NumPy must not then warn that its float types
    # have no subnormals (four warnings per process, every rank of a demo run)
    out = tmp_path / "run"
    args = [str(RECIPE), f"data.dataset={tiny_dataset}", f"output_dir={out}", *TINY_OVERRIDES]
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "frtc_train.cli.main", *args, "train.steps=2"]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "smallest subnormal" not in done.stderr


# -- the demo flow (the shared contract: test_frozen_policy_contract.py) ------------------


def test_velocity_is_the_relative_flow_shifted_by_the_state() -> None:
    net = _random_policy_net(SIM_CAMERAS)
    policy = DemoPolicy(net)
    latents, state, x = _inputs(policy)
    tau = torch.tensor([0.2, 0.5, 0.9])
    offset = state[:, None, :] / net.flow_std
    x_rel = x - (1 - tau)[:, None, None] * offset
    expected = net.head.velocity(x_rel, tau, net.context(latents, state)) - offset
    assert torch.allclose(policy.velocity(x, tau, latents, state), expected, atol=1e-6)
    chunk = torch.randn(3, 6, 4)
    assert torch.allclose(policy.from_policy_actions(policy.to_policy_actions(chunk)), chunk,
                          atol=1e-6)  # fmt: skip


def test_bad_checkpoints_and_configs_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="not a demo policy checkpoint"):
        load_demo_policy(tmp_path)
    with pytest.raises(FrtcUserError, match="action_dim == state_dim"):
        DemoPolicyConfig(state_dim=4, action_dim=3)
    save_demo_policy(_random_policy_net(SIM_CAMERAS), tmp_path / "p")
    (tmp_path / "p" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(FrtcUserError, match="corrupt"):
        load_demo_policy(tmp_path / "p")


def test_unknown_aux_target_is_a_user_error(tiny_dataset: Path) -> None:
    with pytest.raises(FrtcUserError, match="unknown auxiliary target 'gaol'"):
        load_policy_data(tiny_dataset, aux=["gaol"])
    with pytest.raises(FrtcUserError, match=r"sim\.initial_state"):
        load_policy_data(tiny_dataset, aux=["goal"])


# -- rollouts -------------------------------------------------------------------------------


def test_wilson_interval() -> None:
    low, high = wilson_interval(45, 50)
    assert low == pytest.approx(0.7864, abs=1e-3) and high == pytest.approx(0.9565, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    for n in (7, 50, 100):  # the interval contains the rate exactly, also at 0 % and 100 %
        assert wilson_interval(n, n)[1] >= 1.0 and wilson_interval(0, n)[0] <= 0.0


def test_evaluate_policy_runs_short_episodes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    save_demo_policy(_random_policy_net(SIM_CAMERAS), tmp_path / "policy")
    report = tmp_path / "eval.json"
    argv = ["evaluate-policy", str(tmp_path / "policy"), "--episodes", "2", "--max-seconds",
            "0.4", "--execute", "3", "--report", str(report)]  # fmt: skip
    assert frtc_train(argv) == 0
    printed = capsys.readouterr().out
    assert "sync success 0/2" in printed and "episode 1:" in printed
    assert "no success," in printed and "nan" not in printed
    data = json.loads(report.read_text(), parse_constant=pytest.fail)  # strict JSON: no NaN
    assert data["summary"]["mean_success_step"] is None
    assert data["summary"]["episodes"] == 2 and data["summary"]["ci95"][0] == 0.0
    assert [e["steps"] for e in data["episodes"]] == [12, 12]
    assert [e["chunks"] for e in data["episodes"]] == [4, 4]
    assert data["summary"]["sim"]["image_size"] == [32, 32]


def test_evaluate_policy_rejects_a_wrong_folder(tmp_path: Path) -> None:
    assert frtc_train(["evaluate-policy", str(tmp_path), "--episodes", "1"]) == 2


@pytest.mark.integration
def test_sim_aux_targets_come_from_the_scene(tmp_path: Path) -> None:
    """record-sim -> convert -> goal and replayed puck targets match the initial scene."""
    from frtc_data.cli.main import main as frtc_data

    rec, ds = tmp_path / "rec", tmp_path / "ds"
    assert frtc_data(["record-sim", "--episodes", "2", "--output", str(rec), "--size", "32",
                      "32", "--quiet"]) == 0  # fmt: skip
    inputs = [str(p) for p in sorted(rec.glob("episode_*"))]
    assert frtc_data(["convert", *inputs, "--preset", "frtc-sim", "--output", str(ds)]) == 0
    data = load_policy_data(ds, ["scene"], ["goal", "puck"])
    summary = json.loads((rec / "record_sim.json").read_text())["episodes"]
    for position, start in enumerate(data.episode_start.tolist()):
        initial = np.array(summary[position]["initial_state"], dtype=np.float32)
        assert np.allclose(data.aux[start, :2], initial[8:10])  # goal
        assert np.allclose(data.aux[start, 2:], initial[5:7], atol=1e-5)  # puck at frame 0
    end = data.episode_start[0] + data.episode_length[0] - 1
    assert np.linalg.norm(data.aux[end, 2:] - data.aux[end, :2]) < 0.03  # pushed into the goal
