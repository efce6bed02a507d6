"""``FutureRTCRuntime``: a frozen policy + an exported adapter, driven from a robot loop.

Asynchronous execution: at control step ``g`` the robot captures an observation and starts
inference; during the ``d`` steps inference takes, it keeps executing ``d`` *committed*
actions ``a[g..h-1]`` of the previous chunk; at the handoff step ``h = g + d`` the new chunk
takes over. :meth:`FutureRTCRuntime.next_chunk` takes the (stale) observation of step ``g``
and the committed actions and returns the new chunk *aligned to execution time*: its row 0 is
the action for step ``h``. Execute its first ``K`` rows, and call again ``d`` steps before
they run out.

Modes (what the policy is conditioned on, and how the chunk is aligned):

=============  ==================================  =====================================
mode           conditioning                        returned rows (policy chunk ``A``)
=============  ==================================  =====================================
futurertc      adapter's ``z_hat`` and ``s_hat``     ``A[0:H]``
scm            stale latent, adapter's ``s_hat``     ``A[0:H]``
vlash          stale latent, roll-forward ``s~``    ``A[0:H]``
stale          the stale pair as observed          ``A[0:H]``
naive_async    the stale pair as observed          ``A[d:H]`` (skip what is already past)
rtc            the stale pair, guided by the       ``A[d:H]``
               committed and pending actions
=============  ==================================  =====================================

With no committed actions (synchronous use, or an observation that is already at execution
time) every mode conditions on the observation as given and returns ``A[0:H]``.
The language instruction is an argument of each call (``task=``): it goes to the policy's
``sample`` (and RTC's guidance); None uses the policy's default instruction.
An adapter trained on another encoder's latents than the policy's is refused.
Units: states and actions in raw dataset units; images uint8 ``[H, W, 3]`` per camera key.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from frtc_data.encoders.identity import mismatch_message
from frtc_data.errors import FrtcUserError
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.adapter.rollforward import RollForward
from frtc_train.policies.base import FrozenPolicy, Latents, euler_steps, noise_dim, policy_device
from frtc_train.recipe.validate_section import RTC_BETA
from frtc_train.runtime.rtc import prefix_weights, rtc_sample

RUNTIME_MODES = ("futurertc", "scm", "vlash", "stale", "naive_async", "rtc")
ADAPTER_MODES = ("futurertc", "scm")
SHIFTED_MODES = ("naive_async", "rtc")


@dataclass
class Plan:
    """One chunk from :meth:`FutureRTCRuntime.next_chunk`.

    actions: ``[H - shift, A]`` float64, row 0 = the action for the handoff step ``h``
    latents: camera -> ``[1, T, D]`` the latents the policy was conditioned on
    state: ``[S]`` the state the policy was conditioned on
    shift: rows of the policy chunk dropped from its front (0 or ``d``)
    """

    actions: np.ndarray
    latents: Latents
    state: np.ndarray
    shift: int


class FutureRTCRuntime:
    """Aligns a frozen policy's chunks to execution time under an inference delay of ``d`` steps.

    ``policy``: a :class:`~frtc_train.policies.base.FrozenPolicy`; ``adapter``: an exported
    :class:`~frtc_train.adapter.FutureRTCAdapter` (needed by ``futurertc`` and ``scm``; its
    roll-forward serves ``vlash``); ``execute``: K actions per chunk; ``delay``: d steps.
    """

    def __init__(
        self,
        policy: FrozenPolicy,
        adapter: FutureRTCAdapter | None = None,
        *,
        execute: int,
        delay: int,
        mode: str = "futurertc",
        steps: int | None = None,
        seed: int = 0,
        rtc_beta: float = RTC_BETA,
        rollforward: RollForward | None = None,
    ) -> None:
        if mode not in RUNTIME_MODES:
            raise FrtcUserError(f"unknown runtime mode '{mode}'; choose one of {RUNTIME_MODES}")
        self.policy, self.adapter, self.mode = policy, adapter, mode
        self.execute, self.delay = int(execute), int(delay)
        self.steps = euler_steps(policy, steps)
        self.rtc_beta = float(rtc_beta)
        self.rollforward = rollforward or (adapter.rollforward if adapter is not None else None)
        self.device = policy_device(policy)
        if adapter is not None:
            adapter.to(self.device).eval().requires_grad_(False)
        self._check()
        self.noise_dim = noise_dim(policy)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.z_init: Latents | None = None

    def _check(self) -> None:
        h, k, d = self.policy.chunk_size, self.execute, self.delay
        if k < 1 or d < 0:
            raise FrtcUserError(f"execute (K) must be >= 1 and delay (d) >= 0, got {k} and {d}")
        shift = d if self.mode in SHIFTED_MODES else 0
        if shift + k > h:
            raise FrtcUserError(
                f"mode {self.mode} executes A[{shift}:{shift + k}] but the policy's chunk has only "
                f"{h} actions; lower --execute or the delay"
            )
        if self.mode in ADAPTER_MODES and self.adapter is None:
            raise FrtcUserError(f"mode {self.mode} needs an adapter; pass the exported adapter")
        if self.mode == "vlash" and self.rollforward is None:
            raise FrtcUserError("mode vlash needs a roll-forward (pass an adapter or rollforward=)")
        if self.adapter is not None:
            missing = [c for c in self.adapter.config.camera_keys if c not in self.policy.cameras]
            if missing:
                raise FrtcUserError(
                    f"the adapter predicts camera '{missing[0]}', which the policy does not use "
                    f"(it uses {', '.join(self.policy.cameras)}); pair it with its own policy"
                )
            self._check_encoder()
            if d > self.adapter.config.d_max:
                raise FrtcUserError(
                    f"delay {d} is above the adapter's d_max ({self.adapter.config.d_max}); "
                    "validate smaller delays or train the adapter with a larger d_max"
                )

    def _check_encoder(self) -> None:
        """Refuse an adapter trained on latents of another encoder than the policy's."""
        assert self.adapter is not None
        trained = self.adapter.config.encoder_identity()
        own = getattr(self.policy, "encoder_identity", None)
        if trained is None or own is None:
            return  # an adapter exported before identities were recorded, or a bare policy
        message = mismatch_message(
            "the adapter", trained, "the policy", own(),
            "pair the adapter with the policy whose latents it was trained on, or retrain it on "
            "a cache of this policy's encoder",
        )  # fmt: skip
        if message is not None:
            raise FrtcUserError(message)

    # -- episode ---------------------------------------------------------------------------
    def reset(self, images: dict[str, np.ndarray] | None = None, seed: int | None = None) -> None:
        """Start an episode: ``images`` is its first frame (the adapter's ``z[0]``).

        Without ``images`` the first :meth:`next_chunk` call's frame is taken as ``z[0]``.
        ``seed`` reseeds the flow noise (the same seed gives the same noise sequence).
        """
        self.z_init = self.encode(images) if images is not None else None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(int(seed))

    @torch.no_grad()
    def encode(self, images: dict[str, np.ndarray]) -> Latents:
        """uint8 ``[H, W, 3]`` per policy camera key -> latents ``[1, T, D]`` per camera."""
        batch = {}
        for key in self.policy.cameras:
            if key not in images:
                raise FrtcUserError(
                    f"the policy needs camera '{key}' (got {', '.join(images) or 'no camera'})"
                )
            frame = torch.from_numpy(np.ascontiguousarray(images[key]))
            batch[key] = frame[None].to(self.device)
        return self.policy.encode(batch)

    # -- one chunk ---------------------------------------------------------------------------
    def next_chunk(
        self,
        images: dict[str, np.ndarray],
        state: np.ndarray,
        committed: np.ndarray,
        pending: np.ndarray | None = None,
        *,
        latents: Latents | None = None,
        task: str | None = None,
    ) -> Plan:
        """The chunk for execution from the handoff step on.

        ``images``/``state`` ``[S]``: the observation of step ``g``; ``committed`` ``[d, A]``: the
        actions executed during steps ``g..h-1`` (``d`` may be 0, at most the adapter's d_max);
        ``pending`` ``[m, A]``: the previous plan's actions after those (used by ``rtc``).
        ``latents`` (camera -> ``[1, T, D]``) skips encoding ``images``. ``task``: the language
        instruction for this chunk (None: the policy's default instruction).
        """
        extra = {} if task is None else {"task": task}
        z = latents if latents is not None else self.encode(images)
        if self.z_init is None:
            self.z_init = z
        s = torch.as_tensor(np.asarray(state, np.float32)).reshape(1, -1).to(self.device)
        acts = np.asarray(committed, np.float32).reshape(-1, self.policy.action_dim)
        z_used, s_used = self._condition(z, s, acts)
        noise = torch.randn(
            (1, self.policy.chunk_size, self.noise_dim), generator=self.generator
        ).to(self.device)
        d = acts.shape[0]
        if self.mode == "rtc" and d > 0:
            chunk = self._guided(z_used, s_used, noise, acts, pending, task)
        else:
            chunk = self.policy.sample(z_used, s_used, noise, self.steps, **extra)
        shift = d if self.mode in SHIFTED_MODES else 0
        actions = chunk[0].double().cpu().numpy()[shift:]
        state_used = s_used[0].double().cpu().numpy()
        return Plan(actions=actions, latents=z_used, state=state_used, shift=shift)

    @torch.no_grad()
    def _condition(
        self, z: Latents, s: torch.Tensor, acts: np.ndarray
    ) -> tuple[Latents, torch.Tensor]:
        """The pair the policy sees for this mode (stale pair when nothing is committed)."""
        d = acts.shape[0]
        if d == 0 or self.mode in ("stale", "naive_async", "rtc"):
            return z, s
        a = torch.from_numpy(acts)[None].to(self.device)
        mask = torch.ones(1, d, dtype=torch.bool, device=self.device)
        if self.mode == "vlash":
            assert self.rollforward is not None
            return z, self.rollforward.roll(s.float(), a, mask).float()
        assert self.adapter is not None and self.z_init is not None
        keys = self.adapter.config.camera_keys
        out = self.adapter(
            {k: z[k] for k in keys}, {k: self.z_init[k] for k in keys}, s, a, mask,
            torch.tensor([d], device=self.device),
        )  # fmt: skip
        s_hat = out.s_hat.float()
        if self.mode == "scm":
            return z, s_hat
        return {k: out.z_hat[k] if k in out.z_hat else z[k] for k in z}, s_hat

    def _guided(
        self,
        z: Latents,
        s: torch.Tensor,
        noise: torch.Tensor,
        committed: np.ndarray,
        pending: np.ndarray | None,
        task: str | None = None,
    ) -> torch.Tensor:
        """RTC: inpaint ``committed`` (+ decaying ``pending``) at the chunk's front."""
        h, a = self.policy.chunk_size, self.policy.action_dim
        previous = committed if pending is None else np.concatenate([committed, pending], 0)
        previous = np.asarray(previous, np.float32).reshape(-1, a)[:h]
        target = np.concatenate([previous, np.repeat(previous[-1:], h - len(previous), 0)], 0)
        target_t = torch.from_numpy(target)[None].to(self.device)
        weights = prefix_weights(h, committed.shape[0], previous.shape[0])
        flow_target = self.policy.to_policy_actions(target_t)
        return rtc_sample(
            self.policy, z, s, noise, self.steps, flow_target, weights, self.rtc_beta, task=task
        )
