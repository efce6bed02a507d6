"""Record scripted-teleop episodes as real-rig recordings (one file or folder per episode).

Topic layout (ROS 2 types; ``ros1`` recordings use the ROS 1 names):

=====================================  ==============================  ======  ===============
topic                                  type                            rate    clock
=====================================  ==============================  ======  ===============
/cam_scene/color/image_raw/compressed  sensor_msgs/msg/CompressedImage fps     header = capture
/cam_wrist/color/image_raw/compressed  sensor_msgs/msg/CompressedImage fps     header = capture
/follower/joint_states                 sensor_msgs/msg/JointState      100 Hz  header = sample
/leader/joint_states                   sensor_msgs/msg/JointState      100 Hz  header = sample
/sim/success                           std_msgs/msg/Bool               fps     log = tick
/sim/initial_state                     std_msgs/msg/Float64MultiArray  once    log = start
=====================================  ==============================  ======  ===============

Log times are capture times plus a seeded transport latency (cameras ~15 ms, joints ~2 ms, with
jitter and rare spikes); messages are written in log-time order, as a recorder would receive them.
"""

from __future__ import annotations

import errno
import heapq
import itertools
import json
import multiprocessing
import re
import shutil
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from frtc_data.errors import FrtcUserError
from frtc_data.recording import FORMAT_INFO, RecordingWriter, time_ns_to_stamp
from frtc_data.sim import scene
from frtc_data.sim.env import INITIAL_STATE_NAMES, Observation, SimConfig, SimEnv, encode_jpeg
from frtc_data.sim.rollout import (
    EpisodeSeeds,
    RolloutResult,
    SampleHook,
    TickHook,
    teleop_rollout,
)
from frtc_data.sim.teleop import ScriptedTeleop
from frtc_data.workers import interrupts_deferred, sigint_blocked, sigterm_interrupts, stop_workers

CAMERA_TOPICS = {
    camera: f"/cam_{camera}/color/image_raw/compressed" for camera in scene.CAMERA_NAMES
}
FOLLOWER_TOPIC = "/follower/joint_states"
LEADER_TOPIC = "/leader/joint_states"
SUCCESS_TOPIC = "/sim/success"
INITIAL_STATE_TOPIC = "/sim/initial_state"
IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
JOINT_TYPE = "sensor_msgs/msg/JointState"
BASE_TIME_NS = 1_767_225_600 * 10**9  # 2026-01-01 00:00 UTC: episode i starts i * 10 min later
JPEG_QUALITY = 90
SUMMARY_FILE = "record_sim.json"
RECORDING_NAME = re.compile(r"episode_\d{6,}(\.mcap|\.bag)?")  # what episode_path names
STAGING_PREFIX = ".record-partial-"  # the hidden folder a run records into, inside --output
NO_ROOM = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO)  # full disk, quota, size limit


@dataclass(frozen=True)
class EpisodeRecord:
    """What one recorded episode holds (written to ``record_sim.json``)."""

    index: int
    path: str
    frames: int  # control ticks recorded (steps + 1)
    success: bool
    success_time_s: float | None
    duration_s: float
    initial_state: list[float]
    messages: dict[str, int]


def episode_path(output: Path, fmt: str, index: int) -> Path:
    """Where episode ``index`` goes: a folder for rosbag2 formats, else a .bag/.mcap file."""
    info = FORMAT_INFO[fmt]
    if info.is_dir:
        return output / f"episode_{index:06d}"
    return output / f"episode_{index:06d}{'.bag' if fmt == 'ros1' else '.mcap'}"


Driver = Callable[[SimEnv, Observation, EpisodeSeeds, SampleHook, TickHook], RolloutResult]
"""Drives one episode from its reset: ``(env, first, seeds, on_sample, on_tick) -> result``.

``on_sample(t_ns, command)`` must run at every follower joint sample with the command the arm
holds from the next control step on (the leader stream), ``on_tick(obs)`` at every tick."""


def teleop_driver(
    env: SimEnv,
    first: Observation,
    seeds: EpisodeSeeds,
    on_sample: SampleHook,
    on_tick: TickHook,
    operator: str = "human",
) -> RolloutResult:
    """The scripted teleoperator (what ``record-sim`` records); ``operator``: ``human`` or
    ``steady`` (see :mod:`frtc_data.sim.teleop`)."""
    teleop = ScriptedTeleop(seeds.teleop, operator)
    return teleop_rollout(env, teleop, first, on_sample=on_sample, on_tick=on_tick)


def record_episode(
    path: Path,
    fmt: str,
    seed: int,
    index: int,
    config: SimConfig,
    driver: Driver | None = None,
) -> EpisodeRecord:
    """Run episode ``index`` of a run seeded ``seed`` and write it to ``path`` as ``fmt``.

    ``driver`` moves the arm (default: the scripted teleoperator, :func:`teleop_driver`).
    """
    config = replace(config, render=True, jpeg_quality=None)  # raw frames, encoded once below
    seeds = EpisodeSeeds.derive(seed, index)
    start_ns = BASE_TIME_NS + index * 600 * 10**9
    with SimEnv(config) as env, RecordingWriter(path, fmt) as writer:
        first = env.reset(seed=seeds.scene)
        queue = _LogQueue(writer, np.random.default_rng(seeds.transport))
        queue.publish_initial_state(start_ns, env.initial_state)

        def on_sample(t_ns: int, command: np.ndarray) -> None:
            stamp = start_ns + t_ns
            queue.push(FOLLOWER_TOPIC, JOINT_TYPE, stamp, "joint", _follower_msg(env, stamp))
            queue.push(LEADER_TOPIC, JOINT_TYPE, stamp, "joint", _joint_msg(stamp, command))

        def on_tick(obs: Observation) -> None:
            stamp = start_ns + round(obs.step * 1e9 / config.fps)
            for camera, image in obs.images.items():
                queue.push(
                    CAMERA_TOPICS[camera],
                    IMAGE_TYPE,
                    stamp,
                    "camera",
                    _image_msg(stamp, camera, image),
                )
            queue.push(SUCCESS_TOPIC, "std_msgs/msg/Bool", stamp, "none", {"data": obs.success})

        result = (driver or teleop_driver)(env, first, seeds, on_sample, on_tick)
        queue.flush()
        return EpisodeRecord(
            index=index,
            path=str(path),
            frames=result.steps + 1,
            success=result.success,
            success_time_s=None
            if result.success_step is None
            else result.success_step / config.fps,
            duration_s=result.steps / config.fps,
            initial_state=[float(v) for v in env.initial_state],
            messages=writer.counts,
        )


class _LogQueue:
    """Delays messages by a seeded transport latency and writes them in log-time order."""

    def __init__(self, writer: RecordingWriter, rng: np.random.Generator) -> None:
        self._writer = writer
        self._rng = rng
        self._heap: list[tuple[int, int, str, str, dict[str, Any]]] = []
        self._order = itertools.count()

    def publish_initial_state(self, start_ns: int, vector: np.ndarray) -> None:
        """The episode's initial scene (a latched topic), logged at the episode's start."""
        layout = {
            "dim": [
                {"label": ",".join(INITIAL_STATE_NAMES), "size": len(vector), "stride": len(vector)}
            ],
            "data_offset": 0,
        }
        self._writer.write(
            INITIAL_STATE_TOPIC,
            "std_msgs/msg/Float64MultiArray",
            start_ns,
            {"layout": layout, "data": np.asarray(vector, dtype=np.float64)},
        )

    def push(
        self, topic: str, msgtype: str, capture_ns: int, kind: str, msg: dict[str, Any]
    ) -> None:
        """Queue ``msg`` captured at ``capture_ns``; write everything already received."""
        log_ns = capture_ns + self._latency_ns(kind)
        heapq.heappush(self._heap, (log_ns, next(self._order), topic, msgtype, msg))
        while self._heap and self._heap[0][0] <= capture_ns:
            self._write(heapq.heappop(self._heap))

    def flush(self) -> None:
        """Write every queued message."""
        while self._heap:
            self._write(heapq.heappop(self._heap))

    def _write(self, item: tuple[int, int, str, str, dict[str, Any]]) -> None:
        log_ns, _, topic, msgtype, msg = item
        self._writer.write(topic, msgtype, log_ns, msg)

    def _latency_ns(self, kind: str) -> int:
        if kind == "camera":
            latency = 0.015 + self._rng.uniform(-0.004, 0.006)
            if self._rng.random() < 0.01:
                latency += self._rng.uniform(0.01, 0.03)  # a rare transport spike
        elif kind == "joint":
            latency = 0.0012 + self._rng.exponential(0.0008)
        else:
            latency = 0.0
        return round(latency * 1e9)


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": time_ns_to_stamp(stamp_ns), "frame_id": frame_id}


def _joint_msg(stamp_ns: int, position: np.ndarray) -> dict[str, Any]:
    return {
        "header": _header(stamp_ns, "base_link"),
        "name": list(scene.JOINT_NAMES),
        "position": np.asarray(position, dtype=np.float64),
        "velocity": np.zeros(0),
        "effort": np.zeros(0),
    }


def _follower_msg(env: SimEnv, stamp_ns: int) -> dict[str, Any]:
    msg = _joint_msg(stamp_ns, env.follower_position())
    msg["velocity"] = env.follower_velocity()
    msg["effort"] = env.follower_effort()
    return msg


def _image_msg(stamp_ns: int, camera: str, rgb: np.ndarray) -> dict[str, Any]:
    jpeg = encode_jpeg(rgb, JPEG_QUALITY)
    return {
        "header": _header(stamp_ns, f"cam_{camera}_optical"),
        "format": "jpeg",
        "data": jpeg.reshape(-1),
    }


def summary_dict(
    records: list[EpisodeRecord], *, seed: int, fmt: str, config: SimConfig
) -> dict[str, Any]:
    """The run's ``record_sim.json`` content."""
    return {
        "seed": seed,
        "format": fmt,
        "fps": config.fps,
        "image_size": list(config.image_size),
        "joint_names": list(scene.JOINT_NAMES),
        "initial_state_names": list(INITIAL_STATE_NAMES),
        "episodes": [asdict(r) for r in records],
    }


_Job = tuple[Path, str, int, int, SimConfig, Driver | None]  # record_episode's arguments


def record_run(
    output: Path,
    episodes: int,
    *,
    fmt: str = "mcap",
    seed: int = 0,
    config: SimConfig | None = None,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    driver: Driver | None = None,
    label: str = "record-sim",
    notes: dict[str, Any] | None = None,
) -> list[EpisodeRecord]:
    """Record ``episodes`` episodes into ``output`` and write ``output/record_sim.json``.

    ``driver`` (picklable when ``workers`` > 1) moves the arm; default: the scripted teleop.
    ``notes`` (for example the operator) are added to the summary's top level.

    Episodes are written to a hidden folder inside ``output`` and moved into place once all of
    them are complete, ``record_sim.json`` last: a run that fails or is interrupted (Ctrl-C;
    in the main thread also SIGTERM and SIGHUP, raised as ``KeyboardInterrupt``) ends its
    workers and leaves ``output`` as it was (earlier recordings included, even with
    ``overwrite``). With
    ``overwrite`` only earlier recordings (``episode_NNNNNN[.mcap|.bag]``, ``record_sim.json``)
    are replaced; other files in ``output`` are kept.
    """
    if episodes < 1:
        raise FrtcUserError(f"--episodes must be at least 1, got {episodes}")
    with sigterm_interrupts():  # kill, a closed terminal: cleaned up as after Ctrl-C
        return _record_into(
            output, episodes, fmt, seed, config or SimConfig(), workers, overwrite, progress,
            driver, label, notes,
        )  # fmt: skip


def _record_into(
    output: Path,
    episodes: int,
    fmt: str,
    seed: int,
    config: SimConfig,
    workers: int,
    overwrite: bool,
    progress: bool,
    driver: Driver | None,
    label: str,
    notes: dict[str, Any] | None,
) -> list[EpisodeRecord]:
    """:func:`record_run`'s work: record into a staging folder, then move it into place."""
    created = _first_missing(output)  # removed again (when empty) unless the run completes
    old = _prepare_output(output, overwrite)
    staging, done = None, False
    try:
        try:
            staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=output))
        except OSError as err:
            raise FrtcUserError(f"cannot write into --output {output}: {err.strerror}") from err
        jobs = [
            (episode_path(staging, fmt, i), fmt, seed, i, config, driver) for i in range(episodes)
        ]
        try:
            records = _record_all(jobs, workers, progress, label)
            final = [replace(r, path=str(output / Path(r.path).name)) for r in records]
            summary = {**summary_dict(final, seed=seed, fmt=fmt, config=config), **(notes or {})}
            staged_summary = staging / SUMMARY_FILE
            staged_summary.write_text(json.dumps(summary, indent=1) + "\n")
        except OSError as err:
            if err.errno not in NO_ROOM:
                raise
            raise FrtcUserError(
                f"cannot write the recordings into --output {output}: {err.strerror}: free "
                f"space or choose another --output ({output} is left as it was)"
            ) from err
        with interrupts_deferred():  # a signal here would drop the old run and half the new
            for path in old:
                _remove(path)
            for record, placed in zip(records, final, strict=True):
                Path(record.path).rename(placed.path)
            staged_summary.rename(output / SUMMARY_FILE)
            done = True
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        if created is not None and not done:
            _remove_created(output, created)
    return final


def _record_all(jobs: list[_Job], workers: int, progress: bool, label: str) -> list[EpisodeRecord]:
    """Run :func:`record_episode` on every job, in index order, in ``workers`` processes."""
    episodes = len(jobs)
    records: list[EpisodeRecord] = []
    with tqdm(total=episodes, desc=label, unit="ep", disable=not progress) as bar:
        if workers <= 1:
            for job in jobs:
                records.append(record_episode(*job))
                bar.update()
            return records
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=min(workers, episodes), mp_context=context)
        try:
            with sigint_blocked():  # map starts the workers: a terminal's Ctrl-C reaches us only
                results = pool.map(_record_job, jobs)
            for record in results:
                records.append(record)
                bar.update()
        except BaseException:  # Ctrl-C, SIGTERM, a failed episode or a failed write
            stop_workers(pool)  # shutdown() would finish the running episodes; exit, orphan them
            raise
        pool.shutdown()
    return records


def _record_job(job: _Job) -> EpisodeRecord:
    return record_episode(*job)


def _prepare_output(output: Path, overwrite: bool) -> list[Path]:
    """Create ``output``; return the earlier record-sim outputs there, to be replaced.

    They are an error unless ``overwrite``; other files are not record-sim's and are kept.
    """
    if output.exists() and not output.is_dir():
        raise FrtcUserError(f"--output {output} is a file: give a folder")
    old = earlier_outputs(output)
    recordings = [p for p in old if not p.name.startswith(STAGING_PREFIX)]
    if recordings and not overwrite:
        raise FrtcUserError(
            f"{output} already holds recordings ({recordings[0].name}, ...): pass --overwrite "
            "to replace them or choose another --output"
        )
    try:
        output.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a file on the way (NotADirectoryError), no permission, read-only
        raise FrtcUserError(f"cannot create --output {output}: {err.strerror}") from err
    return old


def _first_missing(output: Path) -> Path | None:
    """The outermost folder of ``output`` (itself included) that does not exist yet."""
    missing = None
    for folder in (output, *output.parents):
        if folder.exists():
            break
        missing = folder
    return missing


def _remove_created(output: Path, top: Path) -> None:
    """Remove the folders from ``output`` up to ``top`` that a failed or interrupted run
    created, as long as they are empty (anything put there meanwhile is kept)."""
    folder = output
    while True:
        try:
            folder.rmdir()
        except OSError:
            return
        if folder == top:
            return
        folder = folder.parent


def earlier_outputs(output: Path) -> list[Path]:
    """What an earlier record run left in ``output``: episode recordings (the names
    :func:`episode_path` gives, in any format), ``record_sim.json`` and the hidden staging
    folder of a run that was killed; sorted."""
    if not output.is_dir():
        return []
    return sorted(
        p
        for p in output.iterdir()
        if RECORDING_NAME.fullmatch(p.name)
        or p.name == SUMMARY_FILE
        or (p.name.startswith(STAGING_PREFIX) and p.is_dir())
    )


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
