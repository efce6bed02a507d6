"""Roll-forward modes and rotation maths against known compositions (SciPy as reference)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import rotations
from frtc_train.adapter.rollforward import build_rollforward, from_json, rollforward_names

CONVENTIONS = ["xyz", "zyx", "xzy", "yxz", "XYZ", "ZYX", "YZX", "ZXY"]


def _random_rotvecs(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_rotvec()


def test_axis_angle_matrix_matches_scipy() -> None:
    v = _random_rotvecs(64)
    m = rotations.axis_angle_to_matrix(torch.tensor(v))
    np.testing.assert_allclose(m.numpy(), Rotation.from_rotvec(v).as_matrix(), atol=1e-10)
    back = rotations.matrix_to_axis_angle(m)
    np.testing.assert_allclose(back.numpy(), v, atol=1e-8)


def test_quaternion_round_trip_and_order() -> None:
    rot = Rotation.random(32, random_state=1)
    xyzw = torch.tensor(rot.as_quat())
    m = rotations.to_matrix(xyzw, "quaternion", order="xyzw")
    np.testing.assert_allclose(m.numpy(), rot.as_matrix(), atol=1e-10)
    wxyz = torch.cat([xyzw[:, 3:], xyzw[:, :3]], 1)
    m2 = rotations.to_matrix(wxyz, "quaternion", order="wxyz")
    np.testing.assert_allclose(m2.numpy(), rot.as_matrix(), atol=1e-10)
    q = rotations.from_matrix(m, "quaternion", order="xyzw").numpy()
    same = np.abs(np.sum(q * rot.as_quat(), axis=1))  # q and -q are the same rotation
    np.testing.assert_allclose(same, 1.0, atol=1e-10)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_euler_matches_scipy(convention: str) -> None:
    rng = np.random.default_rng(2)
    angles = rng.uniform(-1.4, 1.4, size=(16, 3))
    m = rotations.euler_to_matrix(torch.tensor(angles), convention)
    ref = Rotation.from_euler(convention, angles).as_matrix()
    np.testing.assert_allclose(m.numpy(), ref, atol=1e-10)
    back = rotations.matrix_to_euler(m, convention)
    np.testing.assert_allclose(back.numpy(), angles, atol=1e-6)


def test_small_and_pi_angles_are_finite_with_gradients() -> None:
    v = torch.tensor([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [math.pi - 1e-6, 0.0, 0.0]],
                     dtype=torch.float64, requires_grad=True)  # fmt: skip
    out = rotations.matrix_to_axis_angle(rotations.axis_angle_to_matrix(v))
    np.testing.assert_allclose(out.detach().numpy(), v.detach().numpy(), atol=1e-6)
    out.sum().backward()
    assert v.grad is not None and torch.isfinite(v.grad).all()


def test_bad_euler_convention_is_a_user_error() -> None:
    with pytest.raises(FrtcUserError, match="Euler convention 'xXz'"):
        rotations.euler_to_matrix(torch.zeros(1, 3), "xXz")


def _committed(actions: list[list[float]], d_max: int) -> tuple[torch.Tensor, torch.Tensor]:
    """One row: pad ``actions`` (d x A) to ``[1, d_max, A]`` with garbage plus its mask."""
    a = torch.full((1, d_max, len(actions[0])), 99.0, dtype=torch.float64)
    a[0, : len(actions)] = torch.tensor(actions, dtype=torch.float64)
    mask = torch.zeros(1, d_max, dtype=torch.bool)
    mask[0, : len(actions)] = True
    return a, mask


def test_absolute_replaces_mapped_dims_with_last_action() -> None:
    rf = build_rollforward("absolute", 4, 2, state_dims=[3, 1], action_dims=[0, 1])
    s = torch.tensor([[1.0, 2.0, 3.0, 4.0]], dtype=torch.float64)
    a, mask = _committed([[10.0, 20.0], [11.0, 21.0], [12.0, 22.0]], d_max=5)
    out = rf.roll(s, a, mask)
    assert out.tolist() == [[1.0, 22.0, 3.0, 12.0]]  # padding (99) never used


@pytest.mark.parametrize("mode", ["absolute", "delta", "delta_pose"])
def test_a_row_with_nothing_committed_keeps_its_state(mode: str) -> None:
    """d = 0 (the observation is at execution time): no padding value becomes a target."""
    options = POSE if mode == "delta_pose" else {}
    rf = build_rollforward(mode, 7, 7, **options)
    state = _pose_state([1.0, 2.0, 3.0], np.array([0.1, -0.2, 0.3]), 0.5).repeat(2, 1)
    a, mask = _committed([[0.01] * 7, [0.02] * 7], d_max=3)
    a, mask = a.repeat(2, 1, 1), torch.cat([torch.zeros_like(mask), mask])
    out = rf.roll(state, a, mask)
    np.testing.assert_allclose(out[0].numpy(), state[0].numpy(), atol=1e-12)
    assert not torch.allclose(out[1], state[1])  # the row with two committed actions moved


def test_delta_sums_only_real_actions() -> None:
    rf = build_rollforward("delta", 3, 2)  # default map: action k -> state k
    s = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    a, mask = _committed([[0.5, -1.0], [0.25, -1.0]], d_max=4)
    assert rf.roll(s, a, mask).tolist() == [[1.75, 0.0, 3.0]]
    diff = rf.ominus(torch.tensor([[2.0, 2.0, 2.0]], dtype=torch.float64), s)
    assert diff.tolist() == [[1.0, 0.0, -1.0]]


def _pose_state(pos: list[float], rotvec: np.ndarray, grip: float) -> torch.Tensor:
    return torch.tensor([[*pos, *rotvec, grip]], dtype=torch.float64)


POSE = {
    "position_state": [0, 1, 2],
    "position_action": [0, 1, 2],
    "rotation_state": [3, 4, 5],
    "rotation_action": [3, 4, 5],
    "gripper_state": [6],
    "gripper_action": [6],
}


@pytest.mark.parametrize("frame", ["world", "body"])
def test_delta_pose_composes_rotations(frame: str) -> None:
    rf = build_rollforward("delta_pose", 7, 7, frame=frame, **POSE)
    start = Rotation.from_rotvec([0.3, -0.2, 0.5])
    steps = Rotation.from_rotvec(_random_rotvecs(3, seed=4) * 0.3)
    acts = [[0.1, 0.0, -0.1, *steps[k].as_rotvec(), float(k)] for k in range(3)]
    a, mask = _committed(acts, d_max=6)
    out = rf.roll(_pose_state([1.0, 2.0, 3.0], start.as_rotvec(), 0.0), a, mask)
    expected = start
    for k in range(3):
        expected = steps[k] * expected if frame == "world" else expected * steps[k]
    np.testing.assert_allclose(out[0, :3].numpy(), [1.3, 2.0, 2.7], atol=1e-12)
    got = Rotation.from_rotvec(out[0, 3:6].numpy())
    assert (got.inv() * expected).magnitude() < 1e-9
    assert out[0, 6].item() == 2.0  # gripper is absolute: the last real action
    # a component-wise sum of rotation vectors is a different (wrong) answer
    summed = start.as_rotvec() + sum(steps[k].as_rotvec() for k in range(3))
    assert (Rotation.from_rotvec(summed).inv() * expected).magnitude() > 1e-3


def test_delta_pose_quaternion_state_euler_actions() -> None:
    opts = dict(POSE, rotation_state=[3, 4, 5, 6], gripper_state=[7], gripper_action=[6])
    rf = build_rollforward(
        "delta_pose", 8, 7, rotation="euler", euler="ZYX", state_rotation="quaternion", **opts
    )
    assert rf.tangent_dim == 7
    start = Rotation.from_euler("ZYX", [0.4, 0.1, -0.3])
    step = Rotation.from_euler("ZYX", [0.2, -0.1, 0.05])
    s = torch.tensor([[0.0, 0.0, 0.0, *start.as_quat(), 1.0]], dtype=torch.float64)
    a, mask = _committed([[0.0, 0.0, 0.0, 0.2, -0.1, 0.05, 0.0]], d_max=2)
    out = rf.roll(s, a, mask)
    got = Rotation.from_quat(out[0, 3:7].numpy())
    assert (got.inv() * (step * start)).magnitude() < 1e-9


@pytest.mark.parametrize("frame", ["world", "body"])
def test_oplus_inverts_ominus(frame: str) -> None:
    rf = build_rollforward("delta_pose", 7, 7, frame=frame, **POSE)
    rng = np.random.default_rng(5)
    base = torch.tensor(np.c_[rng.normal(size=(8, 3)), _random_rotvecs(8, 6), rng.normal(size=8)])
    target = torch.tensor(np.c_[rng.normal(size=(8, 3)), _random_rotvecs(8, 7), rng.normal(size=8)])
    delta = rf.ominus(target, base)
    assert delta.shape == (8, 7)
    back = rf.oplus(base, delta)
    np.testing.assert_allclose(back[:, [0, 1, 2, 6]].numpy(), target[:, [0, 1, 2, 6]].numpy())
    r_back = Rotation.from_rotvec(back[:, 3:6].numpy())
    r_target = Rotation.from_rotvec(target[:, 3:6].numpy())
    assert np.all((r_back.inv() * r_target).magnitude() < 1e-8)


def test_registry_and_json_round_trip() -> None:
    assert rollforward_names() == ["absolute", "delta", "delta_pose"]
    rf = build_rollforward("delta_pose", 7, 7, rotation="euler", euler="xyz", **POSE)
    again = from_json(rf.to_json())
    assert again.to_json() == rf.to_json()
    with pytest.raises(FrtcUserError, match="did you mean 'delta'"):
        build_rollforward("deltaa", 3, 3)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"state_dims": [0, 5], "action_dims": [0, 1]}, "index 5 is outside"),
        ({"state_dims": [0, 1], "action_dims": [0]}, "must pair up"),
        ({"state_dims": [1, 1], "action_dims": [0, 1]}, "lists an index twice"),
    ],
)
def test_bad_dimension_maps_are_user_errors(options: dict, message: str) -> None:
    with pytest.raises(FrtcUserError, match=message):
        build_rollforward("delta", 3, 2, **options)


def test_delta_pose_rotation_width_is_checked() -> None:
    with pytest.raises(FrtcUserError, match="needs 4 dims for 'quaternion'"):
        build_rollforward("delta_pose", 7, 7, state_rotation="quaternion", **POSE)


def test_delta_gain_scales_the_sum_and_is_fitted_from_tuples() -> None:
    rf = build_rollforward("delta", 3, 2, state_dims=[0, 2], gain=[0.5, 2.0])
    state = torch.zeros(1, 3, dtype=torch.float64)
    actions = torch.tensor([[[1.0, 1.0], [1.0, 3.0], [9.0, 9.0]]], dtype=torch.float64)
    mask = torch.tensor([[True, True, False]])
    np.testing.assert_allclose(rf.roll(state, actions, mask).numpy(), [[1.0, 0.0, 8.0]])
    assert from_json(rf.to_json()).gain == [0.5, 2.0]
    # tuples whose states moved 0.3 x and 0.7 x the committed increments
    rng = np.random.default_rng(0)
    committed = torch.from_numpy(rng.normal(size=(256, 4, 2)))
    real = torch.from_numpy(rng.random((256, 4)) < 0.7)
    real[:, 0] = True
    s_g = torch.from_numpy(rng.normal(size=(256, 3)))
    total = (committed * real[..., None]).sum(1)
    s_h = s_g.clone()
    s_h[:, 0] += 0.3 * total[:, 0]
    s_h[:, 2] += 0.7 * total[:, 1]
    unit = build_rollforward("delta", 3, 2, state_dims=[0, 2])
    np.testing.assert_allclose(unit.fit_gain(s_g, s_h, committed, real), [0.3, 0.7])


def test_delta_gain_must_fit_the_map() -> None:
    with pytest.raises(FrtcUserError, match="one positive number per mapped dim"):
        build_rollforward("delta", 3, 2, state_dims=[0, 2], gain=[0.5])
    with pytest.raises(FrtcUserError, match="'auto' is fitted when the adapter is built"):
        build_rollforward("delta", 2, 2, gain="auto")


def test_delta_pose_scales_normalised_libero_actions_into_metres_and_radians() -> None:
    """LIBERO's OSC_POSE reads actions in [-1, 1] as 0.05 m / 0.5 rad per unit."""

    from frtc_train.recipe import load_recipe

    recipes = Path(__file__).resolve().parents[3] / "recipes"
    for name in ("pi05_libero_adapter.yaml", "smolvla_libero_adapter.yaml"):
        recipe = load_recipe(recipes / name)
        options = dict(recipe.task.adapter.rollforward)
        mode = build_rollforward(options.pop("mode"), 8, 7, **options)
        assert recipe.task.data.action_space == "delta_pose"
        state = torch.tensor([[0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 0.04, 0.04]], dtype=torch.float64)
        actions = torch.zeros(1, 3, 7, dtype=torch.float64)
        actions[0, :2, 0] = 1.0  # full speed along x for two steps
        actions[0, :2, 5] = 0.5  # half speed about z
        mask = torch.tensor([[True, True, False]])
        rolled = mode.roll(state, actions, mask)[0].numpy()
        np.testing.assert_allclose(rolled[:3], [0.1 + 2 * 0.05, -0.2, 0.3], atol=1e-12)
        np.testing.assert_allclose(rolled[3:6], [0.0, 0.0, 2 * 0.5 * 0.5], atol=1e-12)
        np.testing.assert_allclose(rolled[6:], [0.04, 0.04])  # the gripper is the SCM's
        assert from_json(mode.to_json()).to_json() == mode.to_json()
    with pytest.raises(FrtcUserError, match="position_scale needs one positive number per dim"):
        build_rollforward("delta_pose", 8, 7, position_state=[0, 1, 2], position_action=[0, 1, 2],
                          rotation_state=[3, 4, 5], rotation_action=[3, 4, 5],
                          position_scale=[0.05, 0.05])  # fmt: skip


def test_a_roll_forward_that_does_not_fit_the_datasets_actions_is_refused(tmp_path) -> None:
    """robot_type (from the cache manifest) or data.action_space names the action space."""
    from frtc_data.cache.format import read_manifest, write_manifest
    from frtc_train.adapter.action_space import check_rollforward
    from frtc_train.cli.main import main
    from tests.fixtures.latent_cache_factory import write_latent_cache

    check_rollforward("frtc_sim_push_relative", "auto", "delta")
    check_rollforward("some_new_arm", "auto", "absolute")  # unknown: accepted
    with pytest.raises(FrtcUserError, match="robot_type 'aloha' records absolute actions"):
        check_rollforward("aloha", "auto", "delta")
    with pytest.raises(FrtcUserError, match=r"action_space is delta_pose but .*\.mode is delta:"):
        check_rollforward(None, "delta_pose", "delta")
    cache = write_latent_cache(tmp_path / "cache", [12, 10])
    manifest = read_manifest(cache)
    manifest.robot_type = "frtc_sim_push_relative"
    write_manifest(cache, manifest)
    debug = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"
    argv = [str(debug), f"data.cache={cache}", f"output_dir={tmp_path / 'run'}"]
    assert main(argv) == 2  # debug.yaml rolls forward absolute targets
    assert main([*argv, "adapter.rollforward.mode=delta", "train.steps=1"]) == 0


def test_a_mistyped_rollforward_option_names_the_nearest_one() -> None:
    with pytest.raises(FrtcUserError, match=r"adapter\.rollforward\.gian .*did you mean 'gain'"):
        build_rollforward("delta", 4, 4, gian="auto")
    with pytest.raises(FrtcUserError, match=r"rollforward\.mdoe .*did you mean 'mode'"):
        build_rollforward("absolute", 4, 4, mdoe="delta")


@pytest.mark.parametrize("mode", ["absolute", "delta"])
def test_actions_wider_than_the_state_need_a_map(mode: str) -> None:
    """With no map written, actions wider than the state are named with both widths and the
    keys to set (it said an index was outside a map the user never wrote)."""
    with pytest.raises(FrtcUserError, match=r"actions have 7 values and the state 3; give adapter"):
        build_rollforward(mode, 3, 7)
    fitted = build_rollforward(mode, 3, 7, state_dims=[0, 1, 2], action_dims=[0, 1, 2])
    assert fitted.options()["action_dims"] == [0, 1, 2]
