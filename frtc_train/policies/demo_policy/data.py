"""The demo policy's training data: a converted LeRobot dataset decoded once into memory.

Frames are decoded sequentially per episode (no random seeks) into uint8 arrays
``[N, H, W, 3]`` per camera; state and action columns come straight from the parquet files.
Optional auxiliary targets (training-only supervision of what the cameras show) come from
the simulated scene: ``goal`` is the goal centre from ``sim.initial_state``; ``puck`` is the
puck centre at every frame, recovered by replaying the episode's actions in the scene from
its ``sim.initial_state`` (exact: a converted sim dataset replays bit-for-bit).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.cache.source import DatasetSource
from frtc_data.errors import FrtcUserError
from frtc_data.sim.scenes import scene_for_robot_type
from frtc_data.video import VideoDecoders

STATE_KEY = "observation.state"
ACTION_KEY = "action"
INITIAL_STATE_KEY = "sim.initial_state"
AUX_TARGETS = {"goal": 2, "puck": 2}  # name -> width (metres, table plane x/y)
GOAL_SLICE = slice(8, 10)  # goal_x, goal_y in sim.initial_state
REPLAY_TOLERANCE = 1e-3  # max |replayed - recorded| state error before puck targets are refused


@dataclass
class PolicyData:
    """One dataset in memory: frames, columns, episodes and auxiliary targets."""

    cameras: list[str]  # feature keys, e.g. observation.images.scene
    frames: dict[str, np.ndarray]  # camera -> uint8 [N, H, W, 3]
    state: np.ndarray  # [N, S] float32
    action: np.ndarray  # [N, A] float32
    episode_start: np.ndarray  # [E] first global frame of each episode
    episode_length: np.ndarray  # [E]
    episode_index: np.ndarray  # [E] dataset episode indices
    aux: np.ndarray | None  # [N, K_aux] float32 or None
    aux_names: list[str]
    fps: float
    robot_type: str = ""  # the dataset's info.json robot_type (names a built-in scene or not)

    @property
    def num_frames(self) -> int:
        """Frames over all episodes."""
        return int(self.state.shape[0])

    def frame_episode(self) -> np.ndarray:
        """Position (0..E-1) of each frame's episode: ``[N]``."""
        return np.repeat(np.arange(len(self.episode_start)), self.episode_length)

    def frames_of(self, positions: list[int]) -> np.ndarray:
        """Global frame indices of the episodes at ``positions`` (sorted)."""
        parts = [
            np.arange(self.episode_start[p], self.episode_start[p] + self.episode_length[p])
            for p in positions
        ]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def load_policy_data(
    root: str | Path,
    cameras: list[str] | None = None,
    aux: list[str] | None = None,
    max_episodes: int | None = None,
    relative: bool = False,
    state_key: str = STATE_KEY,
    action_key: str = ACTION_KEY,
) -> PolicyData:
    """Decode a local LeRobot v3 dataset (optionally its first ``max_episodes``) into memory.

    ``relative``: the policy flows over targets relative to the state, so the action must be
    an absolute target as wide as the state (refused before any frame is decoded: other
    widths, or a built-in scene or env whose actions are relative moves). Non-finite state or action
    values are refused, naming the first one.
    """
    source = DatasetSource(Path(root).expanduser())
    keys = source.resolve_cameras(cameras)
    aux = list(aux or [])
    unknown = [a for a in aux if a not in AUX_TARGETS]
    if unknown:
        raise FrtcUserError(
            f"unknown auxiliary target '{unknown[0]}'; choose from {', '.join(AUX_TARGETS)}"
        )
    columns = list(dict.fromkeys([state_key, action_key]))
    if aux:
        if INITIAL_STATE_KEY not in source.features:
            raise FrtcUserError(
                f"auxiliary targets {aux} need the '{INITIAL_STATE_KEY}' feature of a simulated "
                f"dataset (--preset frtc-sim), which {source.root} lacks; set data.aux: []"
            )
        columns.append(INITIAL_STATE_KEY)
    state_dim = source.feature_dim(state_key, "data.state_key")
    action_dim = source.feature_dim(action_key, "data.action_key")
    if relative and state_dim != action_dim:
        raise FrtcUserError(
            f"dataset {source.root} has '{action_key}' of width {action_dim} and "
            f"'{state_key}' of width {state_dim}: model.relative=true flows over actions "
            "relative to the state and needs equal widths; set model.relative=false"
        )
    robot_type = str(source.meta.robot_type or "")
    if relative and _relative_actions(robot_type):
        raise FrtcUserError(
            f"dataset {source.root} (robot_type {robot_type}) records actions that already are "
            "relative moves, which model.relative=true would take as absolute targets and "
            "subtract the state from; set model.relative=false"
        )
    table = source.read_columns(columns)
    episodes = source.episodes[:max_episodes] if max_episodes else source.episodes
    rows = np.concatenate([np.arange(e.start, e.start + e.length) for e in episodes])
    # a width-1 feature is a scalar column ([N]): every column is [N, dim] from here on
    state, action = (table[k][rows].reshape(len(rows), -1) for k in (state_key, action_key))
    _check_finite(source.root, state_key, state, episodes)
    _check_finite(source.root, action_key, action, episodes)
    lengths = np.array([e.length for e in episodes], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    frames = _decode(source, keys, episodes)
    aux_values = None
    if aux:
        initial = table[INITIAL_STATE_KEY][rows]
        variant = scene_for_robot_type(robot_type)
        sim = variant.sim_options() if variant is not None else {"control": "absolute"}
        aux_values = _aux_targets(aux, initial, state, action, starts, lengths, source.fps, sim)
    return PolicyData(
        cameras=keys, frames=frames, state=state.astype(np.float32),
        action=action.astype(np.float32), episode_start=starts, episode_length=lengths,
        episode_index=np.array([e.index for e in episodes]), aux=aux_values, aux_names=aux,
        fps=source.fps, robot_type=robot_type,
    )  # fmt: skip


def _relative_actions(robot_type: str) -> bool:
    """Whether ``robot_type`` names a built-in scene or env whose actions are relative moves."""
    from frtc_data.envs.metaworld import ROBOT_TYPE as METAWORLD

    variant = scene_for_robot_type(robot_type)
    return robot_type == METAWORLD or (variant is not None and variant.control == "relative")


def _check_finite(root: Path, key: str, values: np.ndarray, episodes: list) -> None:
    """Refuse NaN or infinite ``values [N, dim]`` (rows of ``episodes``), naming the first."""
    bad = ~np.isfinite(values).all(axis=1)
    if not bad.any():
        return
    row = int(np.flatnonzero(bad)[0])
    lengths = np.array([e.length for e in episodes])
    position = int(np.searchsorted(np.cumsum(lengths), row, side="right"))
    frame = row - int(lengths[:position].sum())
    value = values[row][~np.isfinite(values[row])][0]
    count = int(bad.sum())
    raise FrtcUserError(
        f"dataset {root}: '{key}' is {value} at episode {episodes[position].index}, frame "
        f"{frame} ({count} frame{'' if count == 1 else 's'} not finite): the loss would be NaN; "
        "fix or drop those episodes (e.g. with LeRobot's delete_episodes) and train again"
    )


def _decode(source: DatasetSource, keys: list[str], episodes: list) -> dict[str, np.ndarray]:
    """Every frame of ``episodes`` per camera, decoded forward file by file."""
    total = sum(e.length for e in episodes)
    out: dict[str, np.ndarray] = {}
    decoders = VideoDecoders()
    try:
        for key in keys:
            buffer: np.ndarray | None = None
            row = 0
            for episode in episodes:
                span = episode.videos[key]
                for frame in decoders.episode(
                    key, span.path, span.from_ts, episode.length, source.fps
                ):
                    if buffer is None:
                        buffer = np.empty((total, *frame.shape), dtype=np.uint8)
                    buffer[row] = frame
                    row += 1
            assert buffer is not None and row == total
            out[key] = buffer
    finally:
        decoders.close()
    return out


def _aux_targets(
    names: list[str],
    initial: np.ndarray,
    state: np.ndarray,
    action: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    fps: float,
    sim: dict[str, Any],
) -> np.ndarray:
    """``[N, K_aux]`` float32: the requested targets side by side, in ``names`` order."""
    parts = []
    for name in names:
        if name == "goal":
            parts.append(initial[:, GOAL_SLICE].astype(np.float32))
        else:
            parts.append(replay_puck(initial, state, action, starts, lengths, fps, sim))
    return np.concatenate(parts, axis=1)


def replay_puck(
    initial: np.ndarray,
    state: np.ndarray,
    action: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    fps: float,
    sim: dict[str, Any] | None = None,
) -> np.ndarray:
    """Puck centre ``[N, 2]`` at every frame, by replaying each episode's actions (no rendering).

    ``sim``: the dataset's scene as :class:`~frtc_data.sim.SimConfig` fields (its ``control``
    and physics, ``SceneVariant.sim_options``; default: the push scene, absolute targets).

    Refuses when the replayed follower state departs from the recorded one (the dataset is
    not a faithful sim recording, so the targets would be wrong).
    """
    from frtc_data.sim import SimConfig, SimEnv

    if float(fps) != round(fps) or 600 % round(fps):
        raise FrtcUserError(f"puck targets need a dataset fps dividing 600, got {fps}")
    out = np.zeros((state.shape[0], 2), dtype=np.float32)
    env = SimEnv(SimConfig(fps=round(fps), render=False, **(sim or {})))
    try:
        for start, length in zip(starts.tolist(), lengths.tolist(), strict=True):
            obs = env.reset(initial_state=initial[start].astype(np.float64))
            worst = 0.0
            for f in range(length):
                worst = max(worst, float(np.abs(obs.state - state[start + f]).max()))
                out[start + f] = env.object_xy()
                if f + 1 < length:
                    obs = env.step(action[start + f].astype(np.float64))
            if worst > REPLAY_TOLERANCE:
                raise FrtcUserError(
                    f"replaying the episode starting at frame {start} departs from its recorded "
                    f"states by {worst:.3g}: the dataset does not replay in this scene; set "
                    "data.aux without 'puck'"
                )
    finally:
        env.close()
    return out
