"""Scripted-expert episodes of a named env, written as a LeRobot v3 dataset.

Episode ``i`` starts from ``reset(seed=seed + i)``; frame ``t`` holds the observation before
action ``t`` and that action (what the env executed: the expert's, plus optional Gaussian noise
``noise`` clipped to ``[-1, 1]``). An episode ends at the env's success flag (that frame is the
last) and is kept only if it succeeded within the episode limit. Episodes run in ``workers``
processes (each builds its env once; no more than there are episodes) and are written in index
order by :class:`frtc_data.convert.sink.DatasetSink` (atomic, streaming video); dataset episode
``j`` is the ``j``-th kept one, and the summary's ``seeds[j]`` is the seed it reset with.
Ctrl-C, SIGTERM (``frtc-data record-env``) or a failing episode ends every worker and leaves no
dataset behind.

Dataset: ``observation.state`` float32 ``[4]`` (hand xyz, gripper opening), ``action`` float32
``[4]`` (relative EEF ``dx dy dz`` and gripper effort), ``observation.images.<camera>`` video
(with ``lerobot_keys``, ``corner2`` as ``observation.image``, the key of LeRobot's MetaWorld
datasets and checkpoints: :mod:`frtc_data.envs.keys`), ``robot_type``
:data:`frtc_data.envs.metaworld.ROBOT_TYPE`, ``fps`` the env's (80 for MetaWorld).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Generator
from concurrent.futures import ProcessPoolExecutor
from contextlib import closing
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.envs.keys import LEROBOT_CAMERA, LEROBOT_IMAGE, camera_key
from frtc_data.errors import FrtcUserError

Progress = Callable[[int, int], None]  # (episodes done, total)
MIN_VIDEO_SIZE = 32  # SVT-AV1 (LeRobot's default encoder) kills the process on 16x16 and 24x24


@dataclass(frozen=True)
class ExpertRecording:
    """What to record (JSON-able; stored in the summary)."""

    env: str  # SUITE:TASK, e.g. metaworld:push-v3
    episodes: int
    seed: int = 0  # episode i resets with seed + i
    image_size: tuple[int, int] = (64, 64)
    cameras: tuple[str, ...] = ("corner2",)
    noise: float = 0.0  # std of Gaussian noise added to the expert's actions (executed, stored)
    lerobot_keys: bool = False  # write corner2 as observation.image (LeRobot's MetaWorld key)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise FrtcUserError(f"--episodes must be at least 1, got {self.episodes}")
        from frtc_data.envs.metaworld import check_cameras, check_seed

        check_seed(self.seed)
        check_cameras(tuple(self.cameras))
        if self.lerobot_keys and LEROBOT_CAMERA not in self.cameras:
            raise FrtcUserError(
                f"--lerobot-keys writes {LEROBOT_CAMERA} as {LEROBOT_IMAGE}, and --cameras "
                f"{' '.join(self.cameras)} does not record it: add {LEROBOT_CAMERA} or drop "
                "--lerobot-keys"
            )
        if not 0.0 <= self.noise <= 1.0:
            raise FrtcUserError(f"--noise must be in 0..1, got {self.noise}")
        if min(self.image_size) < MIN_VIDEO_SIZE:
            raise FrtcUserError(
                f"--size {self.image_size[0]} {self.image_size[1]} is below {MIN_VIDEO_SIZE}x"
                f"{MIN_VIDEO_SIZE}: the dataset's AV1 encoder (SVT-AV1) crashes on smaller frames"
            )

    def key(self, camera: str) -> str:
        """The dataset key of ``camera`` (``observation.images.<camera>``, or LeRobot's)."""
        return camera_key(camera, self.lerobot_keys)


@dataclass
class ExpertEpisode:
    """One scripted episode: ``T`` frames."""

    index: int
    success: bool
    states: np.ndarray  # [T, 4] float32
    actions: np.ndarray  # [T, 4] float32
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> uint8 [T, H, W, 3]
    physics_s: float = 0.0  # seconds stepping the env (expert included)
    render_s: float = 0.0  # seconds rendering the cameras


def run_expert_episode(env: Any, index: int, spec: ExpertRecording) -> ExpertEpisode:
    """Run the env's scripted expert for one episode (see the module docstring)."""
    rng = np.random.default_rng([spec.seed, index])
    obs, expert = env.reset(seed=spec.seed + index), env.expert()
    states, actions = [], []
    frames: dict[str, list[np.ndarray]] = {c: [] for c in spec.cameras}
    physics = render = 0.0
    while obs.step < env.config.episode_length:
        started = time.perf_counter()
        images = env.render()
        render += time.perf_counter() - started
        started = time.perf_counter()
        action = env.expert_action(expert)
        if spec.noise:
            action = np.clip(action + rng.normal(0.0, spec.noise, action.shape), -1.0, 1.0)
        states.append(obs.state)
        actions.append(action)
        for camera in spec.cameras:
            frames[camera].append(images[camera])
        obs = env.step(action)
        physics += time.perf_counter() - started
        if obs.success:
            break
    return ExpertEpisode(
        index=index, success=obs.success,
        states=np.asarray(states, np.float32), actions=np.asarray(actions, np.float32),
        images={c: np.stack(v) for c, v in frames.items()}, physics_s=physics, render_s=render,
    )  # fmt: skip


def dataset_features(spec: ExpertRecording) -> dict[str, Any]:
    """The LeRobot features of an expert dataset."""
    from frtc_data.convert.sink import video_feature
    from frtc_data.envs.metaworld import ACTION_NAMES, STATE_NAMES

    features: dict[str, Any] = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": list(STATE_NAMES)},
        "action": {"dtype": "float32", "shape": (4,), "names": list(ACTION_NAMES)},
    }
    for camera in spec.cameras:
        features[spec.key(camera)] = video_feature(*spec.image_size)
    return features


_WORKER: dict[str, Any] = {}


def _build(spec: ExpertRecording) -> Any:
    from frtc_data.envs import make_env

    return make_env(spec.env, image_size=spec.image_size, cameras=spec.cameras, render=False)


def _init_worker(spec: dict[str, Any]) -> None:
    recording = ExpertRecording(**spec)
    _WORKER["spec"], _WORKER["env"] = recording, _build(recording)


def _run_worker(index: int) -> ExpertEpisode:
    return run_expert_episode(_WORKER["env"], index, _WORKER["spec"])


def _episodes(spec: ExpertRecording, workers: int) -> Generator[ExpertEpisode]:
    """Every episode in index order, from this process or a pool."""
    if workers == 1:
        with _build(spec) as env:
            for i in range(spec.episodes):
                yield run_expert_episode(env, i, spec)
        return
    from frtc_data.workers import sigint_blocked, stop_workers

    context = multiprocessing.get_context("spawn")
    args = {**asdict(spec), "image_size": tuple(spec.image_size), "cameras": tuple(spec.cameras)}
    pool = ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(args,)
    )
    try:
        with sigint_blocked():  # map starts the workers, which inherit it (see below)
            results = pool.map(_run_worker, range(spec.episodes))
        yield from results
    except BaseException:  # Ctrl-C, SIGTERM, a failed episode or a failed write
        stop_workers(pool)  # shutdown() would run every episode left; kill would orphan them
        raise
    pool.shutdown()


def record_expert_dataset(
    spec: ExpertRecording,
    output: Path,
    *,
    workers: int = 1,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Record ``spec`` into the dataset ``output``; returns a JSON-able summary."""
    from frtc_data.convert.sink import DatasetSink
    from frtc_data.envs.metaworld import ROBOT_TYPE, metaworld_config
    from frtc_data.envs.names import parse_env_name
    from frtc_data.video import quiet_ffmpeg

    if workers < 1:
        raise FrtcUserError(f"--workers must be at least 1, got {workers}")
    workers = min(workers, spec.episodes)  # each worker builds its env (MT1: 5-15 s)
    env_spec = parse_env_name(spec.env)
    if env_spec.suite != "metaworld":
        raise FrtcUserError(f"record-env has scripted experts for MetaWorld only, not {spec.env}")
    # the whole config here, so a bad camera or size fails in this process, not in a worker
    config = metaworld_config(
        env_spec.task, image_size=tuple(spec.image_size), cameras=tuple(spec.cameras)
    )
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    task = TASK_DESCRIPTIONS[env_spec.task]
    started, lengths, steps = time.perf_counter(), [], 0
    seeds: list[int] = []  # the reset seed of each kept episode, in dataset order
    physics = render = 0.0
    with (
        quiet_ffmpeg(),  # LeRobot's writer has FFmpeg print a line per video file it rewrites
        DatasetSink(
            Path(output), fps=config.fps, robot_type=ROBOT_TYPE,
            features=dataset_features(spec), overwrite=overwrite,
        ) as sink,
        closing(_episodes(spec, workers)) as episodes,  # closed on any error: the workers end
    ):  # fmt: skip
        for n, episode in enumerate(episodes, 1):
            physics, render = physics + episode.physics_s, render + episode.render_s
            steps += len(episode.actions)
            if episode.success:
                for t in range(len(episode.actions)):
                    frame = {"observation.state": episode.states[t], "action": episode.actions[t]}
                    for camera, images in episode.images.items():
                        frame[spec.key(camera)] = images[t]
                    sink.add_frame(frame, task)
                lengths.append(sink.save_episode())
                seeds.append(spec.seed + episode.index)
            if progress is not None:
                progress(n, spec.episodes)
        if not seeds:
            raise FrtcUserError(no_success_message(spec, config.episode_length))
        sink.finalize()
    frames = int(sum(lengths))
    return {
        "recording": {**asdict(spec), "image_size": list(spec.image_size)},
        "fps": config.fps, "robot_type": ROBOT_TYPE, "task": task,
        "episodes_run": spec.episodes, "episodes_kept": len(seeds), "seeds": seeds,
        "frames": frames,
        "mean_length": float(np.mean(lengths)) if lengths else 0.0,
        "seconds": time.perf_counter() - started,
        "physics_ms_per_step": 1000 * physics / max(steps, 1),  # expert + MuJoCo, all episodes
        "render_ms_per_frame": 1000 * render / max(steps * len(spec.cameras), 1),
    }  # fmt: skip


def no_success_message(spec: ExpertRecording, limit: int) -> str:
    """Why a recording wrote nothing: the expert solved none of its episodes."""
    last = spec.seed + spec.episodes - 1
    noise = f" with --noise {spec.noise}" if spec.noise else ""
    return (
        f"the scripted expert solved none of the {spec.episodes} episode(s) of {spec.env} "
        f"(seeds {spec.seed}..{last}, {limit} steps each{noise}) and only successful episodes "
        "are kept, so nothing was written: record more --episodes or another --seed"
    )
