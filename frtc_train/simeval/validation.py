"""Modes x delays x episodes in the MuJoCo scene, in one process or a pool of workers.

Every (mode, delay) runs the same episodes: episode ``i`` starts from the scene drawn from
``evaluation_scene(seed, i)`` and its runtime's flow noise is seeded with
``evaluation_scene(seed + 1, i)`` (as ``frtc-train evaluate-policy`` does), so modes differ
only in what they condition on and execute.

Episodes of one (mode, delay) run ``batch`` at a time side by side in one process, one policy
call per chunk for all of them (:mod:`frtc_train.simeval.side_by_side`): on a CPU that is
several times cheaper than one call per episode. The groups are fixed by the settings
(consecutive episode indices), not by the number of workers, so results do not depend on
``--workers``; ``batch = 1`` runs every episode alone.

With ``videos`` set, the episodes that go into the side-by-side videos (see
:mod:`frtc_train.simeval.videos`) also render their scene camera at every step, in whichever
process runs them; rendering leaves the simulation as it is, so their rows do not change.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.workers import sigint_blocked, sigterm_interrupts, stop_workers
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.policies.base import FrozenPolicy, Latents, build_policy
from frtc_train.recipe.validate_section import JPEG_QUALITY, RTC_BETA, TE_DECAY, ValidateConfig
from frtc_train.runtime.futurertc import FutureRTCRuntime, window_problem
from frtc_train.simeval.cameras import policy_images
from frtc_train.simeval.environment import Environment
from frtc_train.simeval.envs import (
    build_environment,
    check_policy_fits,
    default_task,
    env_fps,
    episode_limit,
)
from frtc_train.simeval.loop import LoopConfig, episode_loop
from frtc_train.simeval.metrics import aggregate, episode_summary
from frtc_train.simeval.modes import DEFAULT_VIDEO_MODES, ExecMode, resolve_modes
from frtc_train.simeval.oracle import Oracle
from frtc_train.simeval.report import FULL_EPISODES
from frtc_train.simeval.reuse import load_earlier, reuse_key
from frtc_train.simeval.side_by_side import run_side_by_side
from frtc_train.simeval.sync_eval import evaluation_scene
from frtc_train.simeval.videos import Clips, Task, recorder

Progress = Callable[[int, int], None]  # (done, total)
_SECTION = ValidateConfig()  # the validation's defaults (a recipe's validate: section)
Adapters = dict[str, FutureRTCAdapter]  # "" -> the main adapter, label -> a compared one


@dataclass
class ValidationSettings:
    """What to run (JSON-able; recorded in results.json)."""

    policy_backend: str  # frozen policy backend (demo, smolvla, pi05)
    policy_dir: str  # its local checkpoint folder
    adapter_dir: str | None  # exported adapter folder (None: modes without an adapter only)
    modes: list[str]  # execution modes (see frtc_train.simeval.modes)
    delays: list[int]  # d values in control steps
    episodes: int = _SECTION.episodes  # episodes per (mode, delay)
    episodes_per_delay: list[int] | None = None  # or one count per delay (overrides episodes)
    execute: int = _SECTION.execute  # K actions executed per chunk
    seed: int = _SECTION.seed  # scene seed (evaluate-policy's default: not the training scenes)
    steps: int | None = None  # Euler steps (None: the policy's default)
    max_seconds: float = _SECTION.max_seconds  # episode time-out (simulated seconds)
    image_size: list[int] = field(default_factory=lambda: [96, 96])  # camera [H, W]
    jpeg_quality: int | None = JPEG_QUALITY  # observe through a JPEG round trip like recordings
    te_decay: float = TE_DECAY  # temporal-ensembling weight decay m (ACT's default)
    rtc_beta: float = RTC_BETA  # RTC guidance-weight clip (Black et al.'s default)
    noise_scale: float = 1.0  # the flow's initial noise scale (0: deterministic chunks)
    measure_errors: bool = True  # latent/state error against the oracle for predicting modes
    window: int = 4  # steps either side of a chunk boundary in the kinematics profile
    compare: dict[str, str] = field(default_factory=dict)  # label -> another adapter folder
    scene: str = "push"  # built-in scene (frtc_data.sim.scenes): how actions command the arm
    env: str | None = None  # an env by name (frtc_data.envs, e.g. metaworld:push-v3) instead
    videos: int = _SECTION.videos  # side-by-side videos of the first N initial states (largest d)
    video_modes: list[str] = field(default_factory=lambda: list(DEFAULT_VIDEO_MODES))  # their tiles
    task: str | None = None  # instruction given with every chunk (None: the env's own, in the
    # built-in scene the policy's default)
    delay_free: int = 0  # episodes of sync at d = 0 (no delay, no stall: the paper's Sync.)
    batch: int = _SECTION.batch  # episodes of one (mode, delay) run side by side (1: one by one)
    policy_options: dict[str, Any] = field(default_factory=dict)  # the policy builder's options
    # (a VLA's vlm / tokenizer folder, dtype, device)

    def __post_init__(self) -> None:
        if self.env and self.task is None:  # what the env's datasets and lerobot-eval carry
            self.task = default_task(self)
        if not self.delays or not self.modes:
            raise FrtcUserError("validate needs at least one delay and one mode")
        if self.episodes < 1:
            raise FrtcUserError(f"--episodes must be >= 1 per mode and delay, got {self.episodes}")
        for option, values, what in (
            ("--delays", self.delays, "delay"),
            ("--modes", self.modes, "mode"),
        ):
            twice = next((v for n, v in enumerate(values) if v in values[:n]), None)
            if twice is not None:  # the cell would pool the same episodes twice
                raise FrtcUserError(
                    f"{option}: {what} {twice} is given twice (its cell would count the same "
                    f"episodes twice); give each {what} once"
                )
        self._check_numbers()
        if self.batch < 1:
            raise FrtcUserError(f"--batch must be >= 1 episode, got {self.batch}")
        if self.delay_free < 0:
            raise FrtcUserError(f"--delay-free must be >= 0 episodes, got {self.delay_free}")
        if self.delay_free and self.grid_runs_delay_free:  # tasks() would run the grid's count
            raise FrtcUserError(
                f"--delay-free {self.delay_free}: --modes sync with --delays 0 already runs the "
                "delay-free reference (--episodes episodes); drop --delay-free or 0 from --delays"
            )
        counts = self.episodes_per_delay
        if counts is not None and (len(counts) != len(self.delays) or min(counts) < 1):
            raise FrtcUserError(
                f"--episodes {' '.join(map(str, counts))}: give one count, or one count >= 1 "
                f"for each of the {len(self.delays)} delays ({' '.join(map(str, self.delays))})"
            )
        problem = delay_problem(self.delays, self.execute, self.asynchronous)
        if problem:
            raise FrtcUserError(problem)
        if self.videos < 0:
            raise FrtcUserError(f"--videos must be >= 0, got {self.videos}")
        if self.videos and not self.shown_modes():
            raise FrtcUserError(
                f"--videos: none of the video modes ({' '.join(self.video_modes)}) is validated; "
                "pass --video-modes with some of --modes"
            )

    def _check_numbers(self) -> None:
        """The loop's numeric options: a positive finite time-out, >= 1 Euler step, finite
        baseline parameters (RTC's clip >= 0), >= 1 action executed per chunk."""
        if self.execute < 1:
            raise FrtcUserError(f"--execute must be >= 1 action per chunk, got {self.execute}")
        if not (math.isfinite(self.max_seconds) and self.max_seconds > 0):
            raise FrtcUserError(
                f"--max-seconds must be a positive number of simulated seconds, got "
                f"{self.max_seconds:g}"
            )
        if self.steps is not None and self.steps < 1:
            raise FrtcUserError(f"--steps must be >= 1 Euler step (or left out), got {self.steps}")
        if not math.isfinite(self.te_decay):
            raise FrtcUserError(f"--te-decay must be a finite number, got {self.te_decay:g}")
        if not (math.isfinite(self.rtc_beta) and self.rtc_beta >= 0):
            raise FrtcUserError(f"--rtc-beta must be a number >= 0, got {self.rtc_beta:g}")

    def use_task(self, task: str | None) -> None:
        """Send ``task`` with every chunk (``--task``); None: :func:`default_task`, the env's
        own instruction or the built-in :attr:`scene`'s preset task."""
        self.task = task if task is not None else default_task(self)

    @property
    def grid_runs_delay_free(self) -> bool:
        """The modes x delays grid holds ``sync`` at d = 0, the delay-free reference itself."""
        return "sync" in self.modes and 0 in self.delays

    @property
    def asynchronous(self) -> bool:
        """Some mode computes the next chunk while the current one runs (any but ``sync``)."""
        return any(m != "sync" for m in self.modes)

    def episodes_at(self, delay: int) -> int:
        """Episodes per mode at ``delay`` (``episodes_per_delay``'s count, else ``episodes``)."""
        if self.episodes_per_delay is None:
            return self.episodes
        return self.episodes_per_delay[self.delays.index(delay)]

    def tasks(self) -> list[Task]:
        """Every episode to run: ``(mode, delay, index)``, the delay-free reference first."""
        grid = [
            (m, d, i) for m in self.modes for d in self.delays for i in range(self.episodes_at(d))
        ]
        if self.grid_runs_delay_free:
            return grid
        return [("sync", 0, i) for i in range(self.delay_free)] + grid

    def task_groups(self) -> list[list[Task]]:
        """:meth:`tasks` in the groups that run side by side: up to ``batch`` consecutive
        episodes of one (mode, delay)."""
        groups: list[list[Task]] = []
        for task in self.tasks():
            last = groups[-1] if groups else None
            if last and last[0][:2] == task[:2] and len(last) < self.batch:
                last.append(task)
            else:
                groups.append([task])
        return groups

    def row_order(self) -> tuple[list[str], list[int]]:
        """Modes and delays in the order results list them (``sync`` at d = 0 included)."""
        modes = self.modes if "sync" in self.modes or not self.delay_free else ["sync", *self.modes]
        delays = sorted({*self.delays, 0}) if self.delay_free else list(self.delays)
        return modes, delays

    def shown_modes(self) -> list[str]:
        """The video modes that are validated, in the order of ``video_modes``."""
        return [m for m in self.video_modes if m in self.modes]

    def video_tasks(self) -> list[Task]:
        """The episodes that go into videos: the first ``videos`` initial states of every shown
        mode at the largest delay."""
        d = max(self.delays)
        states = range(min(self.videos, self.episodes_at(d)))
        return [(m, d, i) for m in self.shown_modes() for i in states]


class Validator:
    """Runs groups of episodes for one process: a policy, adapters, scenes and an oracle.

    ``adapters`` maps ``""`` to the main adapter and each ``--compare`` label to its adapter.
    One environment is opened per episode of the largest group (``settings.batch``).
    """

    def __init__(
        self, policy: FrozenPolicy, adapters: Adapters, settings: ValidationSettings
    ) -> None:
        self.policy, self.adapters, self.settings = policy, adapters, settings
        self.env: Environment = build_environment(settings, policy.cameras)  # or --env's
        self.envs: list[Environment] = [self.env]
        self.oracle: Oracle | None = None
        labels = tuple(settings.compare)
        self.modes = {m.name: m for m in resolve_modes(settings.row_order()[0], labels)}
        self._latents: Latents | None = None  # the policy's latents of one frame (check)

    def runtime(self, mode: ExecMode, delay: int) -> FutureRTCRuntime:
        """The runtime that serves ``mode`` at ``delay`` (raises on impossible settings)."""
        s = self.settings
        main = self.adapters.get("")
        if mode.needs_adapter_folder and mode.adapter not in self.adapters:
            raise FrtcUserError(f"mode {mode.name} needs an adapter; pass an adapter CHECKPOINT")
        adapter = self.adapters[mode.adapter] if mode.needs_adapter else None
        rollforward = main.rollforward if main is not None else None
        return FutureRTCRuntime(
            self.policy, adapter, execute=s.execute, delay=delay, mode=mode.runtime,
            steps=s.steps, rtc_beta=s.rtc_beta, rollforward=rollforward,
            noise_scale=s.noise_scale,
        )  # fmt: skip

    def run(
        self, mode_name: str, delay: int, index: int, frames: list[np.ndarray] | None = None
    ) -> dict[str, Any]:
        """One episode's summary row; ``frames`` collects its scene camera at every step."""
        return self.run_group([(mode_name, delay, index)], {} if frames is None else {0: frames})[0]

    def run_group(
        self, tasks: list[Task], frames: dict[int, list[np.ndarray]] | None = None
    ) -> list[dict[str, Any]]:
        """Summary rows of episodes of one (mode, delay), run side by side; ``frames[j]``
        collects the scene camera of ``tasks[j]`` at every step."""
        s, (mode_name, delay, _) = self.settings, tasks[0]
        mode = self.modes[mode_name]
        if any(task[:2] != tasks[0][:2] for task in tasks):
            kinds = sorted({t[:2] for t in tasks})
            raise ValueError(f"a group runs one (mode, delay); got {kinds}")
        if self.oracle is None and (mode.needs_oracle or (mode.predicts and s.measure_errors)):
            self.oracle = Oracle(self.env)
        runtime, loops = self.runtime(mode, delay), []
        for j, (_, _, index) in enumerate(tasks):
            env = self._env(j)
            first = env.reset(seed=evaluation_scene(s.seed, index))
            loop = LoopConfig(
                delay=delay, execute=s.execute, max_steps=episode_limit(s.max_seconds, env),
                measure_errors=s.measure_errors, te_decay=s.te_decay, task=s.task,
            )  # fmt: skip
            shown = (frames or {}).get(j)
            loops.append(episode_loop(
                env, first, runtime, mode, loop, index=index,
                noise_seed=evaluation_scene(s.seed + 1, index), oracle=self.oracle,
                on_step=None if shown is None else recorder(shown),
            ))  # fmt: skip
        traces = run_side_by_side(loops, runtime)
        fps = self.env.fps
        return [episode_summary(trace, fps, s.window) for trace in traces]

    def _env(self, j: int) -> Environment:
        """The ``j``-th environment of a group (opened on first use)."""
        while len(self.envs) <= j:
            self.envs.append(build_environment(self.settings, self.policy.cameras))
        return self.envs[j]

    def check(self) -> None:
        """Fail before any episode: the policy must fit the scene, every runtime must build."""
        s = self.settings
        check_policy_fits(self.policy, self.env, s)
        for mode in self.modes.values():
            for delay in s.delays:
                problem = window_problem(
                    mode.runtime, self.policy.chunk_size, s.execute, delay, name=mode.name
                )
                if problem:
                    raise FrtcUserError(problem)
                try:
                    self._check_horizon(mode, delay)
                    self.runtime(mode, delay)
                    if mode.needs_adapter:
                        self._check_latents(mode)
                except FrtcUserError as err:
                    if not mode.adapter:
                        raise
                    where = f"--compare {mode.adapter}={s.compare[mode.adapter]}"
                    raise FrtcUserError(f"{where}: {err}") from err

    def _check_horizon(self, mode: ExecMode, delay: int) -> None:
        """Refuse a delay beyond the ``d_max`` of the adapter serving ``mode``: it never learned
        to predict that far ahead (the modes without an adapter run at any delay <= K)."""
        adapter = self.adapters.get(mode.adapter) if mode.needs_adapter else None
        if adapter is None or delay <= adapter.config.d_max:
            return
        d_max = adapter.config.d_max
        free = [m for m in self.settings.modes if not self.modes[m].needs_adapter_folder]
        keep = f" (--modes {' '.join(free)} run there)" if free else ""
        raise FrtcUserError(
            f"--delays {delay}: mode {mode.name} runs the adapter, trained for delays up to its "
            f"d_max = {d_max}; pass --delays up to {d_max}, validate the larger delays without "
            f"the adapter's modes in another run{keep}, or train the adapter with a larger d_max"
        )

    def _check_latents(self, mode: ExecMode) -> None:
        """Refuse an adapter whose latent grid or width is not the policy's (it would fail at
        its first chunk, after the modes before it ran). The runtime refuses one that misses a
        camera the policy reads."""
        adapter = self.adapters[mode.adapter]
        layouts = {c.key: c for c in adapter.config.cameras}
        if self._latents is None:
            self.env.reset(seed=evaluation_scene(self.settings.seed, 0))
            images = policy_images(self.policy.cameras, self.env.render())
            self._latents = self.runtime(mode, 0).encode(images)
        for key, layout in layouts.items():
            shape = list(self._latents[key].shape[1:])
            if shape != [layout.tokens, layout.dim]:
                raise FrtcUserError(
                    f"mode {mode.name}: the adapter was trained on latents of camera '{key}' "
                    f"of shape [{layout.tokens}, {layout.dim}] (a {layout.grid[0]}x"
                    f"{layout.grid[1]} grid of width {layout.dim}) but the policy's encoder "
                    f"gives {shape}; pair the adapter with the policy whose latents it was "
                    "trained on"
                )

    def close(self) -> None:
        """Release the GL contexts."""
        for env in self.envs:
            env.close()
        if self.oracle is not None:
            self.oracle.close()


def load_models(settings: ValidationSettings) -> tuple[FrozenPolicy, Adapters]:
    """The frozen policy and the exported adapters (CPU): ``""`` the main one, then labels."""
    policy = build_policy(
        settings.policy_backend, Path(settings.policy_dir), **settings.policy_options
    )
    folders = {"": settings.adapter_dir, **settings.compare}
    adapters = {k: FutureRTCAdapter.from_pretrained(v) for k, v in folders.items() if v}
    return policy, adapters


_WORKER: dict[str, Validator] = {}


def _init_worker(settings: dict[str, Any]) -> None:
    import torch

    torch.set_num_threads(1)
    config = ValidationSettings(**settings)
    _WORKER["validator"] = Validator(*load_models(config), config)


Recorded = dict[int, list[np.ndarray]]  # position in a group -> the frames of its video


def _run_group(group: list[Task], shown: list[int]) -> tuple[list[dict[str, Any]], Recorded]:
    frames: Recorded = {j: [] for j in shown}
    return _WORKER["validator"].run_group(group, frames), frames


def run_validation(
    settings: ValidationSettings,
    *,
    workers: int = 1,
    models: tuple[FrozenPolicy, Adapters] | None = None,
    progress: Progress | None = None,
    clips: Clips | None = None,
    reuse: Path | None = None,
) -> dict[str, Any]:
    """Run every (mode, delay, episode); return ``{"settings", "rows", "episodes", ...}``.

    ``models`` reuses an already loaded policy and adapter in this process (workers load their own).
    ``clips``, when given, receives the frames of ``settings.video_tasks()``. ``reuse``: an
    earlier validation's folder whose episodes are taken over where running them again would
    repeat them exactly (:mod:`frtc_train.simeval.reuse`; ``results["reused"]`` says how many).
    """
    if workers < 1:
        raise FrtcUserError(f"--workers must be >= 1, got {workers}")
    validator = Validator(*(models or load_models(settings)), settings)
    validator.check()
    recorded = set(settings.video_tasks()) if clips is not None else set()
    earlier = load_earlier(reuse, settings) if reuse is not None else None
    taken: list[dict[str, Any]] = []
    jobs = []
    for group in settings.task_groups():
        shown = [j for j, task in enumerate(group) if task in recorded]
        rows = None
        if earlier is not None and not shown:
            rows = earlier.take(group, validator.modes[group[0][0]], settings.batch)
        if rows is None:
            jobs.append((group, shown))
        else:
            taken.extend(rows)
    total = sum(len(group) for group, _ in jobs)
    workers = pool_size(workers, len(jobs))
    episodes: list[dict[str, Any]] = []
    try:
        if workers == 1:
            for group, shown in jobs:
                frames: Recorded = {j: [] for j in shown}
                episodes.extend(validator.run_group(group, frames))
                _keep_clips(group, frames, clips)
                if progress is not None:
                    progress(len(episodes), total)
        else:
            episodes = _run_pool(settings, jobs, workers, progress, total, clips)
    finally:
        validator.close()
    results = summarize(settings, taken + episodes)
    if earlier is not None:
        results["reused"] = {
            "from": str(earlier.folder), "episodes": len(taken), "refused": earlier.refused,
        }  # fmt: skip
    return results


def available_cpus() -> int:
    """The CPUs this process may run on."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else os.cpu_count() or 1


def pool_size(workers: int, groups: int) -> int:
    """The worker processes worth starting for ``groups`` groups of episodes: at most one per
    group and one per CPU (each loads the models; the rows do not depend on the count)."""
    return max(1, min(workers, groups, available_cpus()))


def _keep_clips(group: list[Task], frames: Recorded, clips: Clips | None) -> None:
    if clips is not None:
        for j, shown in frames.items():
            clips[group[j]] = shown


def _run_pool(
    settings: ValidationSettings,
    jobs: list[tuple[list[Task], list[int]]],
    workers: int,
    progress: Progress | None,
    total: int,
    clips: Clips | None,
) -> list[dict[str, Any]]:
    context = multiprocessing.get_context("spawn")
    out: list[dict[str, Any]] = []
    pool = ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(asdict(settings),)
    )
    try:
        with sigterm_interrupts():
            with sigint_blocked():  # submit starts the workers, which inherit the block
                futures = {pool.submit(_run_group, group, shown): group for group, shown in jobs}
            for future in as_completed(futures):
                rows, frames = future.result()
                out.extend(rows)
                _keep_clips(futures[future], frames, clips)
                if progress is not None:
                    progress(len(out), total)
    except BaseException:  # Ctrl-C, kill or a failed episode: shutdown() would run every group
        stop_workers(pool)
        raise
    pool.shutdown()
    return out


def summarize(settings: ValidationSettings, episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Group episode rows by (mode, delay) in the settings' order and aggregate them."""
    fps = env_fps(settings)
    groups: dict[tuple[str, int], list[dict[str, Any]]] = defaultdict(list)
    for row in sorted(episodes, key=lambda r: r["index"]):
        groups[(row["mode"], row["delay"])].append(row)
    modes, delays = settings.row_order()
    rows = [aggregate(groups[(m, d)], fps) for m in modes for d in delays if groups[(m, d)]]
    # in the settings' order, not the order the workers finished in (--workers changes nothing)
    episodes = sorted(episodes, key=lambda r: (modes.index(r["mode"]), r["delay"], r["index"]))
    light = [{k: v for k, v in r.items() if k not in ("kinematics", "profile")} for r in episodes]
    return {
        "settings": asdict(settings), "fps": fps, "rows": rows, "episodes": light,
        "reuse_key": reuse_key(settings), FULL_EPISODES: episodes,
    }  # fmt: skip


def delay_problem(delays: list[int], execute: int, asynchronous: bool) -> str | None:
    """Why ``delays`` do not fit ``K = execute`` (an asynchronous mode requests the next chunk
    within the current one: ``0 <= d <= K``), or None."""
    bad = [d for d in delays if d < 0 or (d > execute and asynchronous)]
    if not bad:
        return None
    return (
        f"delay {bad[0]} is outside 0..K={execute}: the next chunk must be requested within the "
        "current window (raise --execute or lower --delays)"
    )
