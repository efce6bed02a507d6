"""The misalignment analysis with a perfect-forecast chunker instead of a learned policy.

Through a learned policy the misalignment table measures two things at once: what the scene
and its action convention do to a chunk computed ``d`` steps early, and how well that policy
forecasts its own next actions. :class:`ExpertRuntime` removes the second. Its chunk at step
``g`` is what the scene's scripted teleoperator (:mod:`frtc_data.sim.teleop`) does over the
next ``H`` steps if the chunk's own first actions run: it copies the simulation into a private
twin and drives the twin (the ``true`` rows first step the twin through the committed actions,
as the oracle does). It reads the full simulator state, so the image/state split of the
learned table does not exist here: the rows are the stale pair and the true pair, each under
``A[0:K]`` and ``A[d:d+K]``, plus delay-free ``sync``.

It runs in the same loop as every validation (:func:`frtc_train.simeval.loop.run_episode`),
with the same timing, the same evaluation scenes and the same first-chunk rule, and needs no
policy, no images and no training: physics only, about a second per episode. If the stale pair
under ``A[0:K]`` does not fall here, no policy will make the scene show FutureRTC's effect; if
it does and a learned policy's table does not, the policy's forecasts are the bottleneck.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.sim import SimConfig
from frtc_data.sim.scenes import scene_variant
from frtc_data.sim.teleop import ScriptedTeleop
from frtc_train.runtime.futurertc import Plan
from frtc_train.runtime.modes import SHIFTED_MODES
from frtc_train.simeval.environment import MujocoEnvironment, episode_steps
from frtc_train.simeval.loop import LoopConfig, run_episode
from frtc_train.simeval.metrics import episode_summary
from frtc_train.simeval.modes import MODES, misalignment_modes
from frtc_train.simeval.oracle import Oracle
from frtc_train.simeval.sync_eval import evaluation_scene
from frtc_train.simeval.validation import ValidationSettings, summarize

EXPERT_MODES = (
    "stale_obs/stale_state/A[0:K]", "stale_obs/stale_state/A[d:d+K]",
    "true_obs/true_state/A[0:K]", "true_obs/true_state/A[d:d+K]",
)  # fmt: skip


@dataclass(frozen=True)
class _NoCameras:
    """What the loop asks of a runtime's policy: its camera keys (none: the expert reads the
    simulator)."""

    cameras: tuple[str, ...] = ()


class ExpertRuntime:
    """:class:`~frtc_train.runtime.futurertc.FutureRTCRuntime`'s interface, served by the
    scripted teleoperator run ahead in a twin of ``env``.

    ``mode``: ``stale`` (returns ``A[0:H]``) or ``naive_async`` (``A[d:H]``); ``look_ahead``:
    plan from the execution-time state (the twin first runs the committed actions).
    """

    policy = _NoCameras()

    def __init__(
        self, env: MujocoEnvironment, operator: str, horizon: int, *, mode: str, look_ahead: bool
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.env, self.operator, self.horizon = env, operator, int(horizon)
        self.mode, self.look_ahead = mode, look_ahead
        self.twin = env.fork()
        self.teleop = ScriptedTeleop(0, operator)

    def reset(self, images: Any = None, seed: int | None = None) -> None:
        """A new episode: a new teleoperator drawn from ``seed``."""
        del images  # the expert reads the simulator, not the frames
        self.teleop = ScriptedTeleop(0 if seed is None else int(seed), self.operator)

    def next_chunk(
        self,
        images: Any,
        state: np.ndarray,
        committed: np.ndarray,
        pending: np.ndarray | None = None,
        *,
        task: str | None = None,
    ) -> Plan:
        """The teleoperator's next ``H`` actions from now (or from after ``committed``)."""
        del images, state, pending, task  # it reads the simulator itself
        self.twin.restore(self.env.snapshot())
        committed = np.asarray(committed, np.float64).reshape(-1, 4)
        if self.look_ahead:
            for action in committed:
                self.twin.step(action)
        used = self.twin.observe().state.copy()
        sim = self.twin.sim
        actions = []
        for _ in range(self.horizon):
            obs = sim.observe()
            puck, goal = sim.object_xy(), sim.goal_xy()
            leader = self.teleop.command(obs.time_ns * 1e-9, obs.state, puck, goal)
            actions.append(sim.action_for(leader))
            sim.step(actions[-1])
        shift = len(committed) if self.mode in SHIFTED_MODES else 0
        return Plan(actions=np.asarray(actions)[shift:], latents={}, state=used, shift=shift)

    def close(self) -> None:
        self.twin.close()


def expert_settings(
    scene: str, operator: str, delays: list[int], episodes: int, *, execute: int = 8,
    horizon: int = 16, seed: int = 12345, max_seconds: float = 15.0,
) -> ValidationSettings:  # fmt: skip
    """The settings an expert table records (its ``results.json`` reads like validate's).

    Its ``A[d:d+K]`` rows execute actions up to ``d + K`` of the expert's ``H = horizon``
    action chunk: a shorter chunk is refused (``--horizon``), as a policy's is."""
    if horizon < 1:
        raise FrtcUserError(f"--horizon must be >= 1 action, got {horizon}")
    need = execute + max([0, *delays])
    if horizon < need:
        raise FrtcUserError(
            f"--horizon {horizon}: the expert's A[d:d+K] rows execute up to action {need} of "
            f"its chunk (d = {max(delays)}, K = {execute}); pass --horizon {need} or more, or "
            "lower --execute or --delays"
        )
    return ValidationSettings(
        policy_backend="expert", policy_dir=f"scripted {operator} teleoperator, H = {horizon}",
        adapter_dir=None, modes=list(EXPERT_MODES), delays=list(delays), episodes=episodes,
        execute=execute, seed=seed, max_seconds=max_seconds, jpeg_quality=None,
        measure_errors=False, scene=scene, delay_free=episodes,
    )  # fmt: skip


def expert_misalignment(
    settings: ValidationSettings, operator: str, horizon: int
) -> dict[str, Any]:
    """Every expert row of ``settings`` (see :func:`expert_settings`): validate's results."""
    config = SimConfig(render=False, cameras=(), **scene_variant(settings.scene).sim_options())
    with MujocoEnvironment(config) as env:
        oracle = Oracle(env)
        rows, runtimes = [], {}
        try:
            for mode_name, delay, index in settings.tasks():
                spec = MODES[mode_name] if mode_name in MODES else misalignment_modes()[mode_name]
                if mode_name not in runtimes:
                    runtimes[mode_name] = ExpertRuntime(
                        env, operator, horizon, mode=spec.runtime, look_ahead=spec.needs_oracle
                    )
                runtime = runtimes[mode_name]
                loop = LoopConfig(
                    delay=delay, execute=settings.execute, measure_errors=False,
                    max_steps=episode_steps(settings.max_seconds, env.fps),
                )  # fmt: skip
                first = env.reset(seed=evaluation_scene(settings.seed, index))
                trace = run_episode(
                    env, first, runtime, spec, loop, index=index,  # type: ignore[arg-type]
                    noise_seed=index, oracle=oracle,
                )  # fmt: skip
                rows.append(episode_summary(trace, env.fps, settings.window))
        finally:
            oracle.close()
            for runtime in runtimes.values():
                runtime.close()
    return summarize(settings, rows)
