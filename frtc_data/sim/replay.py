"""Replay a converted dataset in the scene and compare the follower's states with the dataset's.

Each episode is reset to its ``sim.initial_state``; its actions are executed at the dataset's
fps (action ``f`` held from frame ``f`` to ``f + 1``) and the replayed follower state at every
frame is compared with ``observation.state``. A correctly converted dataset reproduces its states
to float32 precision; a misaligned one (actions shifted against states) does not.
"""

from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from frtc_data.cache.source import check_layout
from frtc_data.errors import FrtcUserError, one_line
from frtc_data.sim import scene
from frtc_data.sim.env import INITIAL_STATE_NAMES, SimConfig, SimEnv
from frtc_data.sim.scenes import SCENES, scene_for_robot_type
from frtc_data.workers import sigint_blocked, sigterm_interrupts, stop_workers

STATE_KEY = "observation.state"
ACTION_KEY = "action"
INITIAL_STATE_KEY = "sim.initial_state"
SUCCESS_KEY = "sim.success"
JOINT_UNITS = ("rad", "rad", "m", "rad")


@dataclass(frozen=True)
class EpisodeData:
    """The columns of one episode that replay needs."""

    index: int
    states: np.ndarray  # [T, 4] float32, JOINT_NAMES order
    actions: np.ndarray  # [T, 4] float32, JOINT_NAMES order
    initial_state: np.ndarray  # [len(INITIAL_STATE_NAMES)]
    success: np.ndarray | None  # [T] bool, None when the dataset has no sim.success


@dataclass(frozen=True)
class EpisodeReplay:
    """Replay outcome of one episode: per-joint state errors and the success comparison."""

    index: int
    frames: int
    max_error: np.ndarray  # [4] per joint, dataset units
    mean_error: np.ndarray  # [4]
    recorded_success: bool | None
    replayed_success: bool

    @property
    def success_reproduced(self) -> bool | None:
        """Whether the replay ends as the recording did (None: nothing recorded)."""
        if self.recorded_success is None:
            return None
        return self.recorded_success == self.replayed_success

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "episode_index": self.index,
            "frames": self.frames,
            "max_error": dict(zip(scene.JOINT_NAMES, self.max_error.tolist(), strict=True)),
            "mean_error": dict(zip(scene.JOINT_NAMES, self.mean_error.tolist(), strict=True)),
            "recorded_success": self.recorded_success,
            "replayed_success": self.replayed_success,
            "success_reproduced": self.success_reproduced,
        }


def dataset_sim_options(root: Path) -> dict[str, Any]:
    """The scene physics and action convention of the dataset, from ``robot_type`` in
    ``meta/info.json`` (:meth:`SceneVariant.sim_options`).

    ``frtc_sim_push`` (``--preset frtc-sim``) is absolute joint targets,
    ``frtc_sim_push_relative`` (``--preset frtc-sim-relative``) ``relative``,
    ``frtc_sim_push_slide`` (``--preset frtc-sim-slide``) relative with a sliding puck. Any other
    robot_type (or none) is refused: replayed in a guessed scene, relative actions would be
    executed as absolute targets (errors of radians that look like a bad conversion).
    """
    info = json.loads((root / "meta" / "info.json").read_text())
    robot_type = info.get("robot_type")
    variant = scene_for_robot_type(str(robot_type or ""))
    if variant is None:
        known = ", ".join(v.robot_type for v in SCENES.values())
        raise FrtcUserError(
            f"{root}: robot_type {robot_type!r} in meta/info.json is no built-in scene's "
            f"({known}), and replay rebuilds the scene (action convention, physics) from it: "
            "convert the recordings with their scene's preset (record_sim.json names it)"
        )
    return variant.sim_options()


def joint_orders(root: Path) -> dict[str, np.ndarray | None]:
    """Per ``observation.state`` and ``action``: the column order that puts the dataset's
    joints in :data:`~frtc_data.sim.scene.JOINT_NAMES` order (``[4]`` indices), None when
    they are in that order already or are not named by joint.

    A dataset converted with ``select: [wrist, lift, elbow, shoulder]`` holds the joints in
    that order (its ``names`` say so) and is read by name; names that mix the arm's joints
    with others, or repeat one, are refused.
    """
    info = json.loads((root / "meta" / "info.json").read_text())
    features = info.get("features", {})
    orders: dict[str, np.ndarray | None] = {}
    for key in (STATE_KEY, ACTION_KEY):
        names = _joint_names(features.get(key, {}).get("names"))
        joints = list(scene.JOINT_NAMES)
        if names is None or names == joints or not set(names) & set(joints):
            orders[key] = None  # the arm's order, or unnamed (position[0], ...): as stored
        elif sorted(names) == sorted(joints):
            orders[key] = np.array([names.index(j) for j in joints])
        else:
            raise FrtcUserError(
                f"{root}: '{key}' names the joints {names} in meta/info.json; the sim arm's "
                f"are {joints}: convert with a select that names each of them once"
            )
    return orders


def _joint_names(names: object) -> list[str] | None:
    """A feature's ``names`` as a list of strings (LeRobot writes a list, older datasets a
    one-entry dict such as ``{"motors": [...]}``), None when it is neither."""
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list) and all(isinstance(n, str) for n in names):
        return list(names)
    return None


def dataset_fps(root: Path) -> int:
    """The dataset's fps from ``meta/info.json`` (a replayable frtc-sim dataset, checked)."""
    check_layout(root)  # not a v3 dataset root, an older LeRobot format, corrupt, unfinalised
    info = json.loads((root / "meta" / "info.json").read_text())
    features = info.get("features", {})
    if INITIAL_STATE_KEY not in features:
        raise FrtcUserError(
            f"{root} has no '{INITIAL_STATE_KEY}' feature: replay needs datasets converted from "
            "frtc-data record-sim recordings with --preset frtc-sim (frtc-sim-relative, "
            "frtc-sim-slide)"
        )
    for key in (STATE_KEY, ACTION_KEY):
        shape = features.get(key, {}).get("shape")
        if shape != [len(scene.JOINT_NAMES)]:
            raise FrtcUserError(
                f"{root}: '{key}' has shape {shape}; the sim arm has {len(scene.JOINT_NAMES)} "
                "joints"
            )
    fps = info.get("fps")
    if not isinstance(fps, int) or fps < 1 or SimConfig.physics_hz % fps:
        raise FrtcUserError(
            f"{root}: fps {fps!r} in meta/info.json cannot be replayed: the simulator steps at "
            f"{SimConfig.physics_hz} Hz, so record-sim datasets have an fps that divides it"
        )
    return fps


def load_episodes(root: Path, episodes: list[int] | None = None) -> list[EpisodeData]:
    """Read the replay columns of ``episodes`` (default: all) straight from the parquet files,
    state and action in :data:`~frtc_data.sim.scene.JOINT_NAMES` order (:func:`joint_orders`).

    A damaged dataset (an unreadable or cut-off data file, a missing column, episodes that
    ``meta/info.json`` lists but no data file holds, missing or repeated frames, values that
    are not finite or not 4 wide) is a :class:`FrtcUserError` naming what is wrong.
    """
    repeated = sorted({e for e in episodes if episodes.count(e) > 1}) if episodes else []
    if repeated:  # it would be replayed, and counted in the summary, twice
        raise FrtcUserError(f"episode {repeated[0]} is named more than once: name each once")
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise FrtcUserError(f"{root} has no data/*/*.parquet files: is the dataset finalized?")
    columns = ["episode_index", "frame_index", STATE_KEY, ACTION_KEY, INITIAL_STATE_KEY]
    has_success = all(SUCCESS_KEY in _file_columns(f, columns) for f in files)
    try:
        table = pq.read_table(files, columns=[*columns, SUCCESS_KEY] if has_success else columns)
    except (pa.ArrowException, OSError) as err:
        raise FrtcUserError(
            f"the data files of {root} cannot be read ({one_line(err, 200)}): the dataset is "
            "damaged; convert it again"
        ) from err
    if table.num_rows == 0:
        raise FrtcUserError(f"{root} holds no frames: convert it again")
    episode_col = table.column("episode_index").to_numpy()
    available = sorted({int(e) for e in np.unique(episode_col)})
    _check_complete(root, available, table.num_rows)
    wanted = available if episodes is None else episodes
    missing = [e for e in wanted if e not in available]
    if missing:
        raise FrtcUserError(
            f"episode {missing[0]} is not in {root} (it has episodes "
            f"{available[0]}..{available[-1]}, {len(available)} in all)"
        )
    frame_col = table.column("frame_index").to_numpy()
    orders = joint_orders(root)
    return [_episode(table, e, episode_col, frame_col, has_success, orders) for e in wanted]


def _file_columns(path: Path, needed: list[str]) -> list[str]:
    """The column names of one data file, which must hold every ``needed`` one."""
    try:
        names = pq.read_schema(path).names
    except (pa.ArrowException, OSError) as err:
        raise FrtcUserError(
            f"{path} is not a readable parquet file ({one_line(err, 200)}): the dataset is "
            "damaged or was cut off; convert it again"
        ) from err
    absent = [c for c in needed if c not in names]
    if absent:
        raise FrtcUserError(
            f"{path} has no '{absent[0]}' column: the data file was edited or is not from this "
            "dataset; convert it again"
        )
    return list(names)


def _check_complete(root: Path, available: list[int], rows: int) -> None:
    """Every episode and frame ``meta/info.json`` counts is in the data files (none lost)."""
    info = json.loads((root / "meta" / "info.json").read_text())
    total = info.get("total_episodes")
    if isinstance(total, int) and total != len(available):
        absent = [e for e in range(total) if e not in set(available)]
        which = f" (episode {absent[0]} is missing)" if absent else ""
        raise FrtcUserError(
            f"{root}: meta/info.json lists {total} episodes but its data files hold "
            f"{len(available)}{which}: the dataset is incomplete; convert it again"
        )
    frames = info.get("total_frames")
    if isinstance(frames, int) and frames != rows:
        raise FrtcUserError(
            f"{root}: meta/info.json lists {frames} frames but its data files hold {rows}: "
            "the dataset is incomplete or was edited; convert it again"
        )


def _episode(
    table: pa.Table,
    index: int,
    episode_col: np.ndarray,
    frame_col: np.ndarray,
    has_success: bool,
    orders: dict[str, np.ndarray | None],
) -> EpisodeData:
    rows = np.flatnonzero(episode_col == index)
    rows = rows[np.argsort(frame_col[rows], kind="stable")]
    frames = frame_col[rows]
    if not np.array_equal(frames, np.arange(len(rows))):
        at = int(np.flatnonzero(frames != np.arange(len(rows)))[0])
        raise FrtcUserError(
            f"episode {index} has frame_index {int(frames[at])} where frame {at} belongs: its "
            "frames are not 0, 1, 2, ... (rows missing or repeated); convert the dataset again"
        )

    def column(key: str) -> np.ndarray:
        values = table.column(key).take(rows).to_numpy(zero_copy_only=False)
        try:
            array = np.stack(values).astype(np.float32)
        except (TypeError, ValueError) as err:  # rows of different widths, nulls
            raise FrtcUserError(
                f"episode {index}: '{key}' does not hold one number list per frame "
                f"({one_line(err, 120)}); convert the dataset again"
            ) from err
        return array.reshape(len(rows), -1)

    arrays = {key: column(key) for key in (STATE_KEY, ACTION_KEY, INITIAL_STATE_KEY)}
    joints = len(scene.JOINT_NAMES)
    for key in (STATE_KEY, ACTION_KEY):
        if arrays[key].shape[1] != joints:
            raise FrtcUserError(
                f"episode {index}: '{key}' is {arrays[key].shape[1]} wide; the sim arm has "
                f"{joints} joints"
            )
    width = arrays[INITIAL_STATE_KEY].shape[1]
    if width != len(INITIAL_STATE_NAMES):
        raise FrtcUserError(
            f"episode {index}: '{INITIAL_STATE_KEY}' is {width} wide; the scene's initial state "
            f"has {len(INITIAL_STATE_NAMES)} values ({', '.join(INITIAL_STATE_NAMES)}): convert "
            "the record-sim recordings with an frtc-sim preset"
        )
    for key, array in arrays.items():
        bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
        if len(bad):
            raise FrtcUserError(
                f"episode {index}: '{key}' at frame {int(bad[0])} is not finite "
                f"({array[bad[0]].tolist()}); the dataset was edited or damaged"
            )
    for key in (STATE_KEY, ACTION_KEY):
        order = orders.get(key)
        if order is not None:
            arrays[key] = arrays[key][:, order]  # into JOINT_NAMES order
    success = None
    if has_success:
        success = column(SUCCESS_KEY)[:, 0] > 0.5
    return EpisodeData(
        index=index,
        states=arrays[STATE_KEY],
        actions=arrays[ACTION_KEY],
        initial_state=arrays[INITIAL_STATE_KEY][0].astype(np.float64),
        success=success,
    )


def replay_episode(env: SimEnv, episode: EpisodeData) -> EpisodeReplay:
    """Reset ``env`` to the episode's initial state, execute its actions, compare the states."""
    obs = env.reset(initial_state=episode.initial_state)
    frames = len(episode.states)
    replayed = np.empty((frames, len(scene.JOINT_NAMES)), dtype=np.float64)
    replayed[0] = obs.state
    success = obs.success
    for f in range(frames - 1):
        obs = env.step(episode.actions[f].astype(np.float64))
        replayed[f + 1] = obs.state
        success = success or obs.success
    error = np.abs(replayed.astype(np.float32) - episode.states).astype(np.float64)
    recorded = None if episode.success is None else bool(episode.success.any())
    return EpisodeReplay(
        index=episode.index,
        frames=frames,
        max_error=error.max(axis=0),
        mean_error=error.mean(axis=0),
        recorded_success=recorded,
        replayed_success=bool(success),
    )


def replay_dataset(
    root: Path, episodes: list[int] | None = None, *, workers: int = 1
) -> list[EpisodeReplay]:
    """Replay ``episodes`` (default: all) of the dataset at ``root``, in episode order.

    ``workers`` > 1 splits the episodes over that many processes.
    """
    fps = dataset_fps(root)
    config = SimConfig(fps=fps, render=False, **dataset_sim_options(root))
    data = load_episodes(root, episodes)
    if workers <= 1 or len(data) < 2:
        return _replay_all(config, data)
    parts = [data[i::workers] for i in range(min(workers, len(data)))]
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=len(parts), mp_context=context)
    try:
        with sigterm_interrupts():  # kill / a closed terminal stop the workers too
            with sigint_blocked():  # map starts the workers: only this process sees Ctrl-C
                results = pool.map(_replay_all, [config] * len(parts), parts)
            done = [r for part in results for r in part]
    except BaseException:  # Ctrl-C, SIGTERM, a failed episode
        stop_workers(pool)  # shutdown() would replay every part left
        raise
    pool.shutdown()
    order = {episode.index: i for i, episode in enumerate(data)}
    return sorted(done, key=lambda r: order[r.index])


def _replay_all(config: SimConfig, data: list[EpisodeData]) -> list[EpisodeReplay]:
    with SimEnv(config) as env:
        return [replay_episode(env, episode) for episode in data]


def format_episode(result: EpisodeReplay) -> str:
    """One line per episode: frames, per-joint max/mean error, success comparison."""
    joints = ", ".join(
        f"{name} {mx:.2g}/{mean:.2g} {unit}"
        for name, mx, mean, unit in zip(
            scene.JOINT_NAMES, result.max_error, result.mean_error, JOINT_UNITS, strict=True
        )
    )
    if result.recorded_success is None:
        outcome = f"success replayed {_yes(result.replayed_success)} (none recorded)"
    else:
        mark = "reproduced" if result.success_reproduced else "NOT reproduced"
        outcome = (
            f"success recorded {_yes(result.recorded_success)}, replayed "
            f"{_yes(result.replayed_success)}: {mark}"
        )
    return (
        f"episode {result.index}: {result.frames} frames, state error max/mean {joints}; {outcome}"
    )


def format_summary(results: list[EpisodeReplay]) -> str:
    """The summary line over all replayed episodes."""
    worst = np.max([r.max_error for r in results], axis=0)
    mean = np.average([r.mean_error for r in results], axis=0, weights=[r.frames for r in results])
    joint = int(np.argmax(worst))
    compared = [r for r in results if r.success_reproduced is not None]
    reproduced = sum(1 for r in compared if r.success_reproduced)
    successes = sum(1 for r in results if r.replayed_success)
    outcome = (
        f"success reproduced in {reproduced}/{len(compared)}"
        if compared
        else "no recorded success to compare"
    )
    return (
        f"replayed {len(results)} episodes ({sum(r.frames for r in results)} frames): "
        f"max state error {worst[joint]:.3g} {JOINT_UNITS[joint]} ({scene.JOINT_NAMES[joint]}), "
        f"mean {float(mean.mean()):.3g}; {outcome}; {successes}/{len(results)} replays succeed"
    )


def tolerance_failure(results: list[EpisodeReplay], tolerance: float) -> str | None:
    """Why ``results`` fail ``--tolerance`` (one line, naming the worst episode and joint and
    the episodes whose success was not reproduced), or None when they pass."""
    over = [r for r in results if float(r.max_error.max()) > tolerance]
    lost = [r.index for r in results if r.success_reproduced is False]
    if not over and not lost:
        return None
    reasons = []
    if over:
        worst = max(over, key=lambda r: float(r.max_error.max()))
        joint = int(np.argmax(worst.max_error))
        reasons.append(
            f"state error exceeds --tolerance {tolerance:g} in {len(over)}/{len(results)} "
            f"episodes (worst: episode {worst.index}, {scene.JOINT_NAMES[joint]} "
            f"{worst.max_error[joint]:.3g} {JOINT_UNITS[joint]})"
        )
    if lost:
        shown = ", ".join(str(e) for e in lost[:5]) + (", ..." if len(lost) > 5 else "")
        reasons.append(f"recorded success not reproduced in episode(s) {shown}")
    return (
        f"does not replay within tolerance: {'; '.join(reasons)}: check that it was converted "
        "with the preset of the scene it was recorded in (record_sim.json names both) and at "
        "the recorded fps"
    )


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"
