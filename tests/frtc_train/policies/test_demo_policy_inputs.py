"""The demo policy on datasets unlike the sim's: other widths, constant or NaN columns, and
``model.*`` values that cannot build an encoder (refused when the recipe loads)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from frtc_data.encoders.demo import load_demo_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.cli.main import main as frtc_train
from frtc_train.policies.demo_policy.data import load_policy_data
from frtc_train.policies.demo_policy.model import load_demo_policy
from frtc_train.policies.demo_policy.task import compute_stats
from tests.fixtures.dataset_factory import CAMERA_PREFIX, make_lerobot_dataset, synthetic_frame

RECIPE = Path(__file__).resolve().parents[3] / "recipes" / "demo_policy.yaml"
TINY = [
    "model.chunk_size=4", "model.image_size=[16,16]", "model.grid=[4,4]", "model.dim=8",
    "model.widths=[8,8]", "model.keypoints=4", "model.pooled=4", "model.context=16",
    "model.hidden=32", "model.depth=2", "model.num_steps=2", "data.aux=[]",
    "data.eval_episodes=1", "data.cameras=null", "device=cpu", "train.batch_size=4",
    "train.log_every=1", "train.checkpoint_every=2", "train.eval_every=2", "train.progress=false",
    "eval.batches=1", "eval.batch_size=4", "optim.warmup_steps=1", "train.steps=2",
]  # fmt: skip


def _dataset(
    root: Path, state: np.ndarray, action: np.ndarray, lengths: list[int], robot_type: str = ""
) -> Path:
    """A LeRobot dataset with one 24x32 video camera and the given ``state``/``action`` rows."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        CAMERA_PREFIX + "cam": {"dtype": "video", "shape": (24, 32, 3),
                                "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (state.shape[1],), "names": None},
        "action": {"dtype": "float32", "shape": (action.shape[1],), "names": None},
    }  # fmt: skip
    dataset = LeRobotDataset.create(
        "frtc/inputs", fps=10, features=features, root=root, use_videos=True,
        robot_type=robot_type or None,
        video_backend="pyav", rgb_encoder=RGBEncoderConfig(vcodec="h264"),
    )  # fmt: skip
    row = 0
    for episode, length in enumerate(lengths):
        for step in range(length):
            dataset.add_frame({
                CAMERA_PREFIX + "cam": synthetic_frame(24, 32, step, episode, 0),
                "observation.state": state[row], "action": action[row], "task": "t",
            })  # fmt: skip
            row += 1
        dataset.save_episode()
    dataset.finalize()
    return root


def _columns(n: int, width: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, width)).astype(np.float32)


@pytest.mark.integration
def test_action_narrower_than_state_is_refused_then_trains_absolute(tmp_path: Path) -> None:
    # a 6-joint state with a 2-wide action, two cameras of other sizes, fps 50, episodes
    # shorter than the chunk: relative=true (the default) cannot work and must say so
    cameras = {"left": (48, 64), "top": (30, 20)}
    root = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(3, 2, 7), cameras=cameras,
                                state_dim=6, action_dim=2, fps=50)  # fmt: skip
    with pytest.raises(FrtcUserError, match=r"width 2 .* width 6.*model\.relative=false"):
        load_policy_data(root, relative=True)
    out = tmp_path / "run"
    args = [str(RECIPE), f"data.dataset={root}", f"output_dir={out}", *TINY]
    assert frtc_train([*args, "model.relative=false"]) == 0
    policy = load_demo_policy(out / "model")
    assert (policy.state_dim, policy.action_dim) == (6, 2)
    assert policy.fps == 50.0  # a chunk step is 20 ms: closed loops must run at that rate
    encoder = load_demo_encoder(out / "model")  # what cache-latents --encoder demo loads
    assert encoder.weights_sha256() == policy.encoder_identity().weights_sha256


def test_action_width_mismatch_is_one_line_from_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(4, 4), state_dim=3,
                                action_dim=5)  # fmt: skip
    args = [str(RECIPE), f"data.dataset={root}", f"output_dir={tmp_path / 'run'}", *TINY]
    capsys.readouterr()  # LeRobot's writer's progress bars
    assert frtc_train(args) != 0
    err = capsys.readouterr().err.strip()
    assert "model.relative=false" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("robot_type", ["frtc_sim_push_slide", "sawyer_metaworld_relative_eef"])
def test_relative_action_datasets_need_relative_false(tmp_path: Path, robot_type: str) -> None:
    # push-slide's joint deltas and MetaWorld's EEF moves are not targets of the state's dims:
    # subtracting the state from them would bury the moves under the state's spread
    root = _dataset(tmp_path / "ds", _columns(6, 4, 0), _columns(6, 4, 1), [3, 3], robot_type)
    with pytest.raises(FrtcUserError, match=rf"robot_type {robot_type}.*model\.relative=false"):
        load_policy_data(root, relative=True)
    assert load_policy_data(root, relative=False).robot_type == robot_type


@pytest.mark.parametrize("key", ["observation.state", "action"])
def test_nan_in_a_column_is_refused_naming_the_frame(tmp_path: Path, key: str) -> None:
    state, action = _columns(10, 3, 0), _columns(10, 3, 1)
    (state if key == "observation.state" else action)[7, 2] = np.nan  # episode 1, frame 3
    root = _dataset(tmp_path / "ds", state, action, [4, 6])
    with pytest.raises(FrtcUserError, match=rf"'{key}' is nan at episode 1, frame 3"):
        load_policy_data(root)


def test_constant_state_column_normalises_with_unit_std(tmp_path: Path) -> None:
    # column 1 never moves in training (a gripper held open): a deployed value 0.01 away must
    # reach the network as a small number, not 0.01 / 1e-4 = 100
    state, action = _columns(12, 3, 0), _columns(12, 3, 1)
    state[:, 1] = 0.5
    root = _dataset(tmp_path / "ds", state, action, [6, 6])
    data = load_policy_data(root)
    stats = compute_stats(data, np.arange(data.num_frames), 4, relative=True)
    assert torch.isfinite(stats["state_std"]).all() and stats["state_std"][1] == 1.0
    drift = (torch.tensor(0.51) - stats["state_mean"][1]) / stats["state_std"][1]
    assert abs(float(drift)) < 1.0
    assert torch.all(stats["state_std"][[0, 2]] < 1.0)  # moving columns keep their own std


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ("model.depth=0", "model.depth must be >= 1"),
        ("model.chunk_size=0", "model.chunk_size must be >= 1"),
        ("model.keypoints=0", "model.keypoints must be >= 1"),
        ("model.num_steps=0", "model.num_steps must be >= 1"),
        ("model.grid=[0,4]", r"model.grid must be two positive integers"),
        ("model.image_size=[64]", r"model.image_size must be two positive integers"),
        ("model.widths=[12]", "model.widths must be one or more multiples of 8"),
        ("model.widths=[]", "model.widths must be one or more multiples of 8"),
        ("model.grid=[8,8]", r"finer than the encoder's feature map \[4, 4\]"),  # 16 / 2 / 2
        ("data.max_episodes=0", "data.max_episodes must be >= 1"),
    ],
)
def test_bad_model_values_are_refused_when_the_recipe_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture, override: str, match: str
) -> None:
    # refused before the dataset is opened (this one does not exist): no minutes of decoding
    args = [str(RECIPE), f"data.dataset={tmp_path / 'absent'}", f"output_dir={tmp_path / 'r'}"]
    assert frtc_train([*args, *TINY, override]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert re.search(match, err), err


def test_width_one_state_and_action_load_as_columns(tmp_path: Path) -> None:
    # LeRobot stores a feature of shape (1,) as a scalar column: it must still be [N, 1]
    root = _dataset(tmp_path / "ds", _columns(7, 1, 0), _columns(7, 1, 1), [3, 4])
    data = load_policy_data(root, relative=True)
    assert data.state.shape == (7, 1) and data.action.shape == (7, 1)
    stats = compute_stats(data, np.arange(7), 4, relative=True)
    assert stats["flow_std"].shape == (4, 1)


def test_state_under_another_feature_name_is_named_by_data_state_key(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(4, 4), state_dim=3,
                                action_dim=3)  # fmt: skip
    with pytest.raises(FrtcUserError, match=r"no feature 'observation\.joints'.*data\.state_key"):
        load_policy_data(root, state_key="observation.joints")
    out = tmp_path / "run"
    args = [str(RECIPE), f"data.dataset={root}", f"output_dir={out}", *TINY]
    assert frtc_train([*args, "data.state_key=action", "data.action_key=observation.state"]) == 0
    assert load_demo_policy(out / "model").state_dim == 3
