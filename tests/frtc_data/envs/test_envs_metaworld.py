"""Environments by name: MetaWorld through LeRobot's env config on MuJoCo 4, exact forks, LIBERO.

The MetaWorld tests need ``pip install frtc[metaworld]`` and build one env per module (MetaWorld's
``MT1`` takes a few seconds), so they are ``integration``.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from frtc_data.envs import make_env, parse_env_name
from frtc_data.envs.compat import WELD_ROW, mujoco, needs_weld_fix, reset_mocap_welds
from frtc_data.errors import FrtcUserError

WELD_XML = """<mujoco><worldbody><body name="m" mocap="true"/>
<body name="b"><freejoint/><geom size=".1"/></body></worldbody>
<equality><weld body1="m" body2="b"/></equality></mujoco>"""


class _Holder:
    def __init__(self, model: object) -> None:
        self.model = model


def test_weld_reset_fits_this_mujoco() -> None:
    model = mujoco.MjModel.from_xml_string(WELD_XML)
    assert model.eq_data.shape[1] == mujoco.mjNEQDATA
    assert needs_weld_fix() == (mujoco.mjNEQDATA != 11)
    reset_mocap_welds(_Holder(model))
    np.testing.assert_array_equal(model.eq_data[0, :11], WELD_ROW)
    assert not model.eq_data[0, 11:].any()  # MuJoCo 4: mj_setConst keeps the pose given


def test_env_names() -> None:
    for bad in ("push-v3", "gym:push", "metaworld:"):
        with pytest.raises(FrtcUserError, match="SUITE:TASK"):
            parse_env_name(bad)


@pytest.mark.parametrize("bad", ["MetaWorld:push-v3", "metaword:push-v3", "metaworld-push-v3"])
def test_a_misspelt_suite_names_the_right_env(bad: str) -> None:
    with pytest.raises(FrtcUserError, match=r"did you mean metaworld:push-v3\?"):
        parse_env_name(bad)


def test_cameras_are_checked_by_name() -> None:
    from frtc_data.envs.metaworld import MetaWorldConfig

    with pytest.raises(FrtcUserError, match="'Corner2' \\(did you mean 'corner2'"):
        MetaWorldConfig(cameras=("Corner2",))
    with pytest.raises(FrtcUserError, match="twice"):
        MetaWorldConfig(cameras=("corner2", "topview", "corner2"))


@pytest.mark.parametrize(
    ("bad", "hint"),
    [("corner2,topview", "separated by spaces: corner2 topview"),
     ("observation.image", "LeRobot's key of the camera corner2: name corner2"),
     ("observation.images.corner3", "the dataset key of the camera 'corner3'")],
)  # fmt: skip
def test_a_camera_list_or_key_names_the_cameras(bad: str, hint: str) -> None:
    """Several cameras in one argument or a dataset key used to get a spelling guess (or none,
    for observation.image); the line now says what was meant."""
    from frtc_data.envs.metaworld import check_cameras

    with pytest.raises(FrtcUserError, match=re.escape(hint)):
        check_cameras((bad,))


def test_libero_is_refused_with_the_reason() -> None:
    with pytest.raises(FrtcUserError, match=r"mujoco<3\.4"):
        make_env("libero:libero_spatial")
    with pytest.raises(FrtcUserError, match="unknown LIBERO suite"):
        make_env("libero:nope")


@pytest.fixture(scope="module")
def env():  # type: ignore[no-untyped-def]
    pytest.importorskip("metaworld")
    with make_env("metaworld:push-v3", image_size=(32, 32), render=False) as built:
        yield built


@pytest.mark.integration
def test_unknown_task_names_the_nearest() -> None:
    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError, match="push-v3"):
        make_env("metaworld:psh-v3")
    spec = parse_env_name(" metaworld: push-v3 ")
    assert (spec.suite, spec.task, spec.name) == ("metaworld", "push-v3", "metaworld:push-v3")


@pytest.mark.integration
@pytest.mark.parametrize(
    ("bad", "first"),
    [("PUSH-V3", "push-v3"), ("push-v2", "push-v3"), ("door_open_v3", "door-open-v3"),
     ("pick-place", "pick-place-v3"), ("metaworld-push-back-v3", "push-back-v3")],
)  # fmt: skip
def test_a_wrong_task_name_fails_early_with_the_valid_names(bad: str, first: str) -> None:
    """Wrong case, ``_``, an old version, no version or LeRobot's prefix: the v3 name comes
    first, then the whole list; ``parse_env_name`` already refuses it (before any model loads)."""
    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError, match=rf"did you mean {first}[,?]") as err:
        parse_env_name(f"metaworld:{bad}")
    message = str(err.value)
    assert "the 50 MetaWorld v3 tasks are assembly-v3," in message and "window-open-v3" in message
    assert "\n" not in message


@pytest.mark.integration
def test_a_difficulty_group_is_not_a_task() -> None:
    pytest.importorskip("metaworld")
    with pytest.raises(FrtcUserError, match="'easy' is LeRobot's group of 28 tasks"):
        parse_env_name("metaworld:easy")


@pytest.mark.integration
def test_lerobot_config_sets_rate_and_limit(env) -> None:  # type: ignore[no-untyped-def]
    from lerobot.envs.configs import MetaworldEnv

    cfg = MetaworldEnv(task="push-v3")
    assert (env.config.fps, env.config.episode_length) == (cfg.fps, cfg.episode_length)
    assert env.task_description


@pytest.mark.integration
@pytest.mark.parametrize("seed", [0, 1])
def test_scripted_expert_succeeds(env, seed: int) -> None:  # type: ignore[no-untyped-def]
    obs, expert = env.reset(seed=seed), env.expert()
    while not obs.success and obs.step < env.config.episode_length:
        obs = env.step(env.expert_action(expert))
    assert obs.success and obs.step < 150
    assert obs.state.shape == (4,)


@pytest.mark.integration
@pytest.mark.parametrize("seed", [-1, 1.5, "3"])
def test_a_bad_seed_is_a_user_error(env, seed: object) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(FrtcUserError, match="non-negative integer"):
        env.reset(seed=seed)


@pytest.mark.integration
def test_frames_wider_than_metaworlds_framebuffer_render() -> None:
    """MetaWorld's XML sets a 640x480 offscreen buffer; sizes up to 1024 still render."""
    pytest.importorskip("metaworld")
    with make_env("metaworld:reach-v3", image_size=(8, 1024), cameras=("topview",)) as wide:
        frame = wide.observe().images["topview"]
    assert frame.shape == (8, 1024, 3) and frame.std() > 1


@pytest.mark.integration
def test_seeds_place_the_object(env) -> None:  # type: ignore[no-untyped-def]
    env.reset(seed=0)
    a = env.object_xy(), env.goal_xy()
    env.reset(seed=0)
    np.testing.assert_array_equal(env.object_xy(), a[0])
    env.reset(seed=1)
    assert not np.array_equal(env.object_xy(), a[0]) or not np.array_equal(env.goal_xy(), a[1])


def _run(env, actions: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    for action in actions:
        env.step(action)
    return env.state(), env.render()["corner2"]


@pytest.mark.integration
def test_fork_and_restore_are_exact(env) -> None:  # type: ignore[no-untyped-def]
    env.reset(seed=4)
    expert = env.expert()
    for _ in range(15):
        env.step(env.expert_action(expert))
    snapshot = env.get_state()
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, 4) for _ in range(10)]
    state_a, image_a = _run(env, actions)
    env.set_state(snapshot)
    state_b, image_b = _run(env, actions)
    np.testing.assert_array_equal(state_a, state_b)
    np.testing.assert_array_equal(image_a, image_b)
    assert image_a.shape == (32, 32, 3) and image_a.std() > 5  # the scene, not a blank frame
    env.set_state(snapshot)
    with env.fork() as twin:
        state_c, image_c = _run(twin, actions)
        assert twin.goal_xy().tolist() == env.goal_xy().tolist()
    np.testing.assert_array_equal(state_a, state_c)
    np.testing.assert_array_equal(image_a, image_c)
    env.set_state(snapshot)
    moved = _run(env, [a * 0.5 for a in actions])[0]
    assert not np.array_equal(moved, state_a)  # the comparison can fail


@pytest.mark.integration
def test_target_is_the_mocap_goal(env) -> None:  # type: ignore[no-untyped-def]
    env.reset(seed=2)
    action = np.array([1.0, -0.5, 0.25, 1.0])
    target = env.target_of(action)
    env.step(action)
    np.testing.assert_allclose(target[:3], env.data.mocap_pos[0], atol=1e-12)
    assert target[3] == 1.0
    hold = env.config.hold_action(env.state(), last=action)
    np.testing.assert_array_equal(hold, [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(env.hold_action(env.state()), [0.0, 0.0, 0.0, -1.0])
    assert env.fps == 80.0 and env.goal_distance() > 0


@pytest.mark.integration
@pytest.mark.parametrize("task", ["pick-place-v3", "button-press-topdown-v3", "sweep-into-v3"])
def test_other_experts_succeed(task: str) -> None:
    pytest.importorskip("metaworld")
    with make_env(f"metaworld:{task}", render=False) as other:
        obs, expert = other.reset(seed=0), other.expert()
        while not obs.success and obs.step < other.config.episode_length:
            obs = other.step(other.expert_action(expert))
        assert obs.success and obs.step < 200


def _mt50() -> list[str]:
    try:
        from metaworld.env_dict import MT50_V3
    except ImportError:
        return []
    return sorted(MT50_V3)


@pytest.mark.slow
@pytest.mark.parametrize("task", _mt50())
def test_every_mt50_task_runs_by_name(task: str) -> None:
    """Each MT50 task by name: seeded placement (same seed, same scene; another seed, another
    scene), state ``[4]``, a non-blank frame, an exact fork (about 1 s per task)."""
    with make_env(f"metaworld:{task}", image_size=(16, 16), render=False) as env:
        first = env.reset(seed=0).state, env.object_xy(), env.goal_xy(), env.get_state().physics
        again = env.reset(seed=0).state, env.object_xy(), env.goal_xy(), env.get_state().physics
        for a, b in zip(first, again, strict=True):
            np.testing.assert_array_equal(a, b)
        other = env.reset(seed=1).state, env.object_xy(), env.goal_xy(), env.get_state().physics
        assert any(not np.array_equal(a, b) for a, b in zip(first, other, strict=True))
        rng = np.random.default_rng(0)
        actions = [rng.uniform(-1, 1, 4) for _ in range(3)]
        with env.fork() as twin:
            state_a, _ = _run(twin, actions)
        state_b, frame = _run(env, actions)
        np.testing.assert_array_equal(state_a, state_b)
        assert state_b.shape == (4,) and frame.shape == (16, 16, 3) and frame.std() > 5


@pytest.mark.integration
def test_every_camera_renders_upright() -> None:
    """Each camera's frame has the world's up at its top: MuJoCo's camera y axis (the image's
    up), turned over where frtc turns the frame by 180 degrees, points away from the floor.
    MetaWorld's XML mounts corner, corner2 and corner3 upside down; only corner2 used to be
    turned (as LeRobot turns it), so corner and corner3 were recorded upside down."""
    from frtc_data.envs.metaworld import CAMERAS

    pytest.importorskip("metaworld")
    with make_env("metaworld:reach-v3", image_size=(24, 24), cameras=CAMERAS) as env:
        frames = env.reset(seed=0).images
        renderer = env._renderer  # the same renderer, so the same pixels before any turn
        for camera in CAMERAS:
            renderer.update_scene(env.data, camera=camera)
            raw = renderer.render()
            turned = np.array_equal(frames[camera], raw[::-1, ::-1])
            assert turned or np.array_equal(frames[camera], raw), camera
            axis = env.data.camera(camera).xmat.reshape(3, 3)[:, 1]  # image up, unturned
            up = -axis if turned else axis
            assert up[2] > -1e-6, f"{camera} renders upside down (image up {up.round(2)})"


@pytest.mark.integration
def test_corner2_looks_like_lerobots_frame() -> None:
    """frtc's corner2 frame is LeRobot's ``observation.image`` of the same seed (its wrapper
    renders 480x480 with MuJoCo's defaults) up to shadows, reflections and anti-aliasing: the
    same orientation and the same grey skybox behind the scene. The skybox used to be off,
    which left a black background no LeRobot-trained checkpoint had seen (mean difference 41
    of 255 instead of 8)."""
    pytest.importorskip("metaworld")
    from frtc_data.envs.compat import ensure_metaworld_compat

    ensure_metaworld_compat()  # MetaWorld 3.0 on MuJoCo 4, for LeRobot's wrapper too
    from lerobot.envs.metaworld import MetaworldEnv as LeRobotMetaworldEnv

    wrapper = LeRobotMetaworldEnv(task="reach-v3")
    try:
        reference = wrapper.reset(seed=3)[0]["pixels"].astype(np.float64)
    finally:
        wrapper.close()
    with make_env("metaworld:reach-v3", image_size=reference.shape[:2]) as env:
        frame = env.reset(seed=3).images["corner2"].astype(np.float64)
    assert np.abs(frame - reference).mean() < 15
    assert np.abs(frame[::-1, ::-1] - reference).mean() > 30  # orientation matters here
