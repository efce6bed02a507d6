"""SimEnv: determinism, exact forks and resets, follower lag, cameras that show the scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from frtc_data.errors import FrtcUserError
from frtc_data.sim import INITIAL_STATE_NAMES, JOINT_NAMES, SimConfig, SimEnv
from frtc_data.sim.env import HOME

WIGGLE = np.array([[-0.6, 1.6, 0.0, 0.4], [-0.9, 1.9, 0.03, -0.3], [-0.7, 1.4, 0.01, 0.2]])


def _drive(env: SimEnv, steps: int) -> np.ndarray:
    """Step through a fixed action pattern; return the states ``[steps, 4]``."""
    return np.stack([env.step(WIGGLE[k % len(WIGGLE)]).state for k in range(steps)])


@pytest.fixture
def env() -> SimEnv:
    with SimEnv(SimConfig(render=False)) as sim:
        yield sim


def test_same_seed_same_scene_and_trajectory(env: SimEnv) -> None:
    env.reset(seed=5)
    first, scene_a = _drive(env, 40), env.initial_state
    env.reset(seed=5)
    second = _drive(env, 40)
    np.testing.assert_array_equal(first, second)
    env.reset(seed=6)
    assert not np.array_equal(env.initial_state, scene_a)


def test_reset_from_initial_state_is_exact(env: SimEnv) -> None:
    env.reset(seed=11)
    vector = env.initial_state
    assert vector.shape == (len(INITIAL_STATE_NAMES),)
    np.testing.assert_array_equal(vector, vector.astype(np.float32))  # survives a float32 dataset
    reference = _drive(env, 30)
    env.reset(seed=99)
    env.reset(initial_state=vector.astype(np.float32))
    np.testing.assert_array_equal(_drive(env, 30), reference)


def test_fork_continues_bit_identically(env: SimEnv) -> None:
    env.reset(seed=2)
    _drive(env, 17)
    twin = env.fork()
    try:
        np.testing.assert_array_equal(_drive(twin, 25), _drive(env, 25))
        np.testing.assert_array_equal(twin.object_xy(), env.object_xy())
    finally:
        twin.close()


def test_set_state_rewinds(env: SimEnv) -> None:
    env.reset(seed=3)
    _drive(env, 5)
    snapshot = env.get_state()
    ahead = _drive(env, 12)
    env.set_state(snapshot)
    np.testing.assert_array_equal(_drive(env, 12), ahead)


def test_follower_lags_its_commands(env: SimEnv) -> None:
    obs = env.reset(seed=0)
    target = obs.state + np.array([0.4, -0.4, 0.0, 0.0])
    after_one = env.step(target).state
    assert np.abs(after_one - target)[:2].min() > 0.15  # one 33 ms step covers well under half
    for _ in range(45):
        settled = env.step(target).state
    np.testing.assert_allclose(settled[:2], target[:2], atol=0.02)


def test_state_is_joints_only_and_steps_count_time(env: SimEnv) -> None:
    obs = env.reset(seed=0)
    assert obs.state.shape == (len(JOINT_NAMES),) and obs.step == 0 and obs.time_ns == 0
    np.testing.assert_allclose(obs.state, HOME, atol=1e-6)
    obs = env.step(obs.state)
    assert obs.step == 1 and obs.time_ns == 1_000_000_000 // 30
    assert obs.images == {}


def test_scene_angles_are_radians(env: SimEnv) -> None:
    shoulder = env.model.joint("shoulder")
    np.testing.assert_allclose(shoulder.range, [-2.4, 2.4])


def test_bad_configs_and_states_are_user_errors() -> None:
    with pytest.raises(FrtcUserError, match="multiple"):
        SimConfig(fps=7)
    with pytest.raises(FrtcUserError, match="camera"):
        SimConfig(cameras=("top",))
    with SimEnv(SimConfig(render=False)) as sim:
        with pytest.raises(FrtcUserError, match="10 finite values"):
            sim.reset(initial_state=np.zeros(3))
        bad_version = sim.initial_state
        bad_version[0] = 7.0
        with pytest.raises(FrtcUserError, match="version"):
            sim.reset(initial_state=bad_version)
        with pytest.raises(ValueError, match="4 finite"):
            sim.step(np.zeros(3))


def _red_centroid(image: np.ndarray) -> np.ndarray:
    red = (image[..., 0] > 150) & (image[..., 1] < 70) & (image[..., 2] < 70)
    assert red.sum() >= 4, "the puck is not visible"
    return np.argwhere(red).mean(axis=0)


def test_cameras_show_the_puck_and_goal_and_follow_it() -> None:
    with SimEnv(SimConfig(image_size=(96, 96))) as sim:
        obs = sim.reset(seed=1)
        assert set(obs.images) == {"scene", "wrist"}
        scene_img = obs.images["scene"]
        assert scene_img.shape == (96, 96, 3) and scene_img.dtype == np.uint8
        green = (scene_img[..., 1] > 140) & (scene_img[..., 0] < 90) & (scene_img[..., 2] < 100)
        assert green.sum() >= 10, "the goal is not visible"
        before = _red_centroid(scene_img)
        moved = sim.initial_state
        moved[5] += 0.08  # puck x: 8 cm further from the arm
        after = _red_centroid(sim.reset(initial_state=moved).images["scene"])
        assert np.linalg.norm(after - before) > 3.0  # pixels


def test_as_frame_uses_the_dataset_keys() -> None:
    with SimEnv(SimConfig(image_size=(16, 16))) as sim:
        frame = sim.reset(seed=0).as_frame()
    assert set(frame) == {
        "observation.state",
        "observation.images.scene",
        "observation.images.wrist",
    }
    assert frame["observation.state"].dtype == np.float32


def test_jpeg_observations_match_what_the_recorder_stores(tmp_path: Path) -> None:
    """Every camera frame record-sim stores, decoded, is what a JPEG SimEnv observes."""
    from frtc_data.convert.images import decode_image
    from frtc_data.readers.base import capture_stamp_ns
    from frtc_data.readers.open import open_recording
    from frtc_data.sim import EpisodeSeeds, Observation, ScriptedTeleop, teleop_rollout
    from frtc_data.sim.record import BASE_TIME_NS, CAMERA_TOPICS, record_episode

    size = (32, 40)
    path = tmp_path / "episode.mcap"
    record = record_episode(path, "mcap", seed=3, index=0, config=SimConfig(image_size=size))
    stored: dict[str, dict[int, np.ndarray]] = {camera: {} for camera in CAMERA_TOPICS}
    topics = {topic: camera for camera, topic in CAMERA_TOPICS.items()}
    with open_recording(path) as recording:
        for message in recording.messages(list(topics)):
            payload = message.decode()
            stamp = capture_stamp_ns(payload)
            assert stamp is not None
            step = round((stamp - BASE_TIME_NS) * 30 / 1e9)  # the capture tick (30 fps)
            assert stamp == BASE_TIME_NS + round(step * 1e9 / 30)
            stored[topics[message.topic]][step] = decode_image(message.msgtype, payload)
    # the same episode observed through SimEnv's JPEG round trip (record-sim's seeding)
    seen: dict[str, list[np.ndarray]] = {camera: [] for camera in CAMERA_TOPICS}

    def on_tick(obs: Observation) -> None:
        for camera, image in obs.images.items():
            seen[camera].append(image)

    seeds = EpisodeSeeds.derive(3, 0)
    with SimEnv(SimConfig(image_size=size, jpeg_quality=90)) as sim:
        first = sim.reset(seed=seeds.scene)
        np.testing.assert_array_equal(sim.initial_state, record.initial_state)
        teleop_rollout(sim, ScriptedTeleop(seeds.teleop), first, on_tick=on_tick)
    for camera in CAMERA_TOPICS:
        assert (
            sorted(stored[camera]) == list(range(record.frames)) == list(range(len(seen[camera])))
        )
        for step, frame in enumerate(seen[camera]):
            np.testing.assert_array_equal(frame, stored[camera][step], err_msg=f"{camera} {step}")
    with SimEnv(SimConfig(image_size=size)) as raw:  # and it is not the raw render
        assert not np.array_equal(raw.reset(seed=seeds.scene).images["wrist"], seen["wrist"][0])


def test_success_needs_the_puck_held_in_the_goal() -> None:
    config = SimConfig(render=False, hold_time_s=0.2)
    with SimEnv(config) as sim:
        vector = sim.initial_state
        vector[8:10] = vector[5:7] + np.array(
            [0.01, 0.0]
        )  # goal 1 cm from the puck: already inside
        sim.reset(initial_state=vector)
        hold = sim.initial_state[1:5]
        flags = [sim.step(hold).success for _ in range(config.hold_steps)]
    assert flags[-1] and not any(flags[:-1])
    with SimEnv(SimConfig(render=False, success_radius=0.005)) as strict:
        strict.reset(initial_state=vector)
        assert not any(strict.step(hold).success for _ in range(30))


def test_wrist_camera_sees_the_puck_while_pushing() -> None:
    from frtc_data.sim import EpisodeSeeds, Observation, ScriptedTeleop, teleop_rollout

    seen: list[int] = []
    with SimEnv(SimConfig(image_size=(48, 48))) as sim:
        seeds = EpisodeSeeds.derive(0, 0)
        first = sim.reset(seed=seeds.scene)

        def on_tick(obs: Observation) -> None:
            wrist = obs.images["wrist"]
            red = (wrist[..., 0] > 150) & (wrist[..., 1] < 70) & (wrist[..., 2] < 70)
            seen.append(int(red.sum()))

        result = teleop_rollout(sim, ScriptedTeleop(seeds.teleop), first, on_tick=on_tick)
    assert result.success
    assert min(seen[-10:]) >= 20  # at the end the puck sits in front of the paddle


def _slide(friction: float | None) -> float:
    """Metres the puck travels in 1 s from 0.3 m/s, the arm holding still (relative zeros)."""
    config = SimConfig(render=False, control="relative", sliding_friction=friction)
    with SimEnv(config) as sim:
        sim.reset(seed=3)
        start = sim.object_xy()
        sim.data.qvel[sim.model.joint("puck").dofadr[0]] = 0.3  # along +x
        for _ in range(30):
            sim.step(np.zeros(4))
        return float(np.linalg.norm(sim.object_xy() - start))


def test_a_lower_sliding_friction_lets_the_puck_slide_on() -> None:
    default, slippery = _slide(None), _slide(0.1)
    assert default > 0.005  # it moved at all
    assert slippery > 2.5 * default  # push-slide's puck keeps going after a push
    with pytest.raises(FrtcUserError, match="sliding_friction must be in"):
        SimConfig(sliding_friction=0.0)


def test_render_mixed_pictures_one_scenes_arm_with_anothers_objects() -> None:
    with SimEnv(SimConfig(image_size=(48, 48))) as sim:
        sim.reset(seed=3)
        first, arm_scene = sim.get_state(), sim.initial_state
        sim.reset(seed=8)
        second, object_scene = sim.get_state(), sim.initial_state
        combined = np.concatenate([arm_scene[:5], object_scene[5:]])  # q0.* then puck, goal
        expected = sim.reset(initial_state=combined).images
        mixed = sim.render_mixed(robot=first, objects=second)
        assert mixed.keys() == expected.keys()
        for camera in expected:
            np.testing.assert_array_equal(mixed[camera], expected[camera])
            assert not np.array_equal(mixed[camera], sim.render_mixed(first, first)[camera])
        np.testing.assert_array_equal(sim.get_state().physics, first.physics)  # left in robot
