"""Record the frozen policy's own asynchronous rollouts in the simulated scene, like teleop data.

``frtc-train record-rollouts POLICY --episodes N --output DIR`` writes episodes with exactly the
topic layout of ``frtc-data record-sim`` (cameras, follower and leader joint streams, success,
initial state), but the leader stream carries the actions the robot executed while the policy
ran asynchronously: chunks of ``K`` actions, each computed from the observation of ``d`` steps
before its first action, with ``d`` drawn per chunk from ``[d_min, d_max]`` (the ``stale`` mode
of ``frtc-train validate``, run by the one simulation loop; with ``adapter_dir`` the
``futurertc`` mode, the policy conditioned on that adapter's predictions). Converted and cached
next to the teleop episodes, they give the adapter training tuples whose committed actions are
the policy's own chunks, the inputs it sees when deployed (DAgger-style data;
``docs/validation.md``, "Closed-loop rollouts").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.errors import FrtcUserError
from frtc_data.sim.env import Observation, SimEnv
from frtc_data.sim.rollout import EpisodeSeeds, RolloutResult, SampleHook, TickHook
from frtc_train.recipe.validate_section import EPISODE_SECONDS, JPEG_QUALITY
from frtc_train.simeval.environment import MujocoEnvironment, episode_steps
from frtc_train.simeval.loop import LoopConfig, run_episode
from frtc_train.simeval.modes import MODES

MAX_SECONDS = EPISODE_SECONDS  # the teleop recorder's and the validation's episode time-out
SCENE_SIZE = (64, 64)  # camera [H, W] for a policy that records no training frame size
TAIL_SECONDS = 0.3  # recorded after success, as the teleop recorder does


@dataclass
class PolicyDriver:
    """A picklable episode driver (:data:`frtc_data.sim.record.Driver`) running the policy.

    The policy is loaded once per process, on first use.
    """

    policy_dir: str
    backend: str = "demo"
    execute: int = 8  # K actions per chunk
    delays: tuple[int, int] = (1, 8)  # d is drawn uniformly from [d_min, d_max] per chunk
    seed: int = 0
    adapter_dir: str | None = None  # run the futurertc mode with this adapter (None: stale)
    _runtime: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        low, high = int(self.delays[0]), int(self.delays[1])
        if not 1 <= low <= high <= self.execute:
            raise FrtcUserError(
                f"delays {low}..{high} must satisfy 1 <= d_min <= d_max <= K = {self.execute} "
                "(a chunk must still be running when the next observation is taken)"
            )
        self.delays = (low, high)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_runtime": None}

    @property
    def mode(self) -> str:
        """The execution mode the rollouts run: ``futurertc`` with an adapter, else ``stale``."""
        return "stale" if self.adapter_dir is None else "futurertc"

    def runtime(self) -> Any:
        """This process's :class:`~frtc_train.runtime.FutureRTCRuntime` in :attr:`mode`."""
        if self._runtime is None:
            import torch

            from frtc_train.adapter import FutureRTCAdapter
            from frtc_train.policies.base import build_policy
            from frtc_train.runtime.futurertc import FutureRTCRuntime

            torch.set_num_threads(1)
            policy = build_policy(self.backend, self.policy_dir, device="cpu")
            adapter = None
            if self.adapter_dir is not None:
                adapter = FutureRTCAdapter.from_pretrained(self.adapter_dir).eval()
                d_max = adapter.config.d_max
                if self.delays[1] > d_max:
                    raise FrtcUserError(
                        f"--delays {self.delays[0]} {self.delays[1]}: the --adapter was trained "
                        f"for delays up to its d_max = {d_max}; pass a D_MAX of at most {d_max} "
                        "or train the adapter with a larger d_max"
                    )
            self._runtime = FutureRTCRuntime(
                policy, adapter, execute=self.execute, delay=self.delays[1], mode=self.mode,
                rollforward=None if adapter is None else adapter.rollforward,
            )  # fmt: skip
        return self._runtime

    def __call__(
        self,
        env: SimEnv,
        first: Observation,
        seeds: EpisodeSeeds,
        on_sample: SampleHook,
        on_tick: TickHook,
    ) -> RolloutResult:
        """Run one asynchronous episode; every executed action goes to the leader stream."""
        runtime = self.runtime()
        rng = np.random.default_rng([self.seed, seeds.teleop])
        noise_seed = int(rng.integers(2**31))
        following: list[np.ndarray] = []  # the action of the next control step

        def sample(t_ns: int) -> None:  # the leader: absolute targets of the next action
            on_sample(t_ns, env.target_of(following[0]))

        def announce(action: np.ndarray) -> None:
            if not following:  # before the first step: the leader's first sample
                following.append(action)
                sample(0)
            following[0] = action

        scene = MujocoEnvironment.around(env, on_joint_sample=sample, jpeg_quality=JPEG_QUALITY)
        config = LoopConfig(
            delay=self.delays[1], execute=self.execute,
            max_steps=episode_steps(MAX_SECONDS, scene.fps), measure_errors=False,
            tail_steps=round(TAIL_SECONDS * scene.fps), plan_first=True, float32_actions=True,
        )  # fmt: skip
        trace = run_episode(
            scene, first, runtime, MODES[self.mode], config, noise_seed=noise_seed,
            delays=lambda: int(rng.integers(self.delays[0], self.delays[1] + 1)),
            on_step=lambda _env, obs: on_tick(obs), on_next=announce,
        )  # fmt: skip
        return RolloutResult(trace.steps, trace.success, trace.success_step)


def record_rollouts(
    policy_dir: Path,
    output: Path,
    episodes: int,
    *,
    backend: str = "demo",
    execute: int = 8,
    delays: tuple[int, int] = (1, 8),
    seed: int = 1,
    image_size: tuple[int, int] | None = None,
    scene: str | None = None,
    fmt: str = "mcap",
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    adapter_dir: Path | None = None,
) -> list[Any]:
    """Record ``episodes`` policy rollouts into ``output`` (``record_sim.json`` included);
    with ``adapter_dir`` the policy runs conditioned on that adapter (``futurertc``).

    ``image_size`` ``[H, W]`` defaults to the policy's training frames (as ``validate``
    renders them; :data:`SCENE_SIZE` for a policy that records none), so the policy sees and
    the recordings hold frames like its training data's."""
    from frtc_data.sim.env import SimConfig
    from frtc_data.sim.record import record_run
    from frtc_train.simeval.envs import check_scene_fits
    from frtc_train.simeval.sync_eval import resolve_scene

    if not Path(policy_dir).is_dir():
        raise FrtcUserError(f"policy checkpoint {policy_dir} is not a folder")
    if adapter_dir is not None and not Path(adapter_dir).is_dir():
        raise FrtcUserError(f"adapter {adapter_dir} is not a folder (pass its model/ folder)")
    adapter = None if adapter_dir is None else str(adapter_dir)
    driver = PolicyDriver(str(policy_dir), backend, execute, delays, seed, adapter)
    policy = driver.runtime().policy  # fail early on a wrong checkpoint, before any episode
    check_scene_fits(policy)
    variant = resolve_scene(policy, scene)
    if image_size is None:
        height, width = getattr(policy, "frame_size", None) or SCENE_SIZE
        image_size = (int(height), int(width))
    return record_run(
        output, episodes, fmt=fmt, seed=seed,
        config=SimConfig(image_size=image_size, **variant.sim_options()),
        workers=workers, overwrite=overwrite, progress=progress, driver=driver,
        label="record-rollouts",
        notes={"scene": variant.name, "preset": variant.preset},  # as record-sim's summary
    )  # fmt: skip
