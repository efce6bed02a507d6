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
futurertc_rtc  as futurertc, guided toward the     ``A[0:H]``
               pending actions (RTC's soft mask)
=============  ==================================  =====================================

With no committed actions (synchronous use, or an observation that is already at execution
time) every mode conditions on the observation as given and returns ``A[0:H]``.
The language instruction is an argument of each call (``task=``): it goes to the policy's
``sample`` (and RTC's guidance); None uses the policy's default instruction.
An adapter trained on another encoder's latents than the policy's is refused.
Units: states and actions in raw dataset units; images uint8 ``[H, W, 3]`` per camera key.

Inputs (:mod:`frtc_train.runtime.inputs`): numpy arrays, CPU torch tensors or lists of any
float width; ``state`` ``[S]`` (or ``[1, S]``), ``committed`` ``[d, A]`` (or ``[1, d, A]``, one
``[A]`` action, an empty list). Frames of any size (the policy's encoder resizes them); extra
cameras are ignored. Refused in one line naming the input: a missing camera, a frame that is
not uint8 ``[H, W, 3]`` (channels-first, float, RGBA), a state or action of another width, a
non-finite value, and a call whose delay ``d = len(committed)`` is above the adapter's d_max
(adapter modes) or leaves fewer than ``K`` actions (shifted modes). The delay may change from
call to call; ``d = 0`` uses the observation as given. Also refused: images not in a dict, a
task that is not a string, a seed that is not a whole number >= 0 and an ``rtc_beta`` that is
not a number >= 0. At construction an adapter or roll-forward built for another state or action
width, or (when the adapter recorded it) another chunk size, is refused naming both; an adapter
of another latent grid or width is refused then when the policy exposes its encoder (``grid``,
``dim``: the LeRobot backends), else at the first frame encoded, before any chunk is returned.
The adapter runs in float32 on the policy's device (the runtime moves and casts it).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from frtc_data.encoders.identity import identity_differences, mismatch_message
from frtc_data.errors import FrtcUserError
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.adapter.rollforward import RollForward
from frtc_train.policies.base import (
    FrozenPolicy,
    Latents,
    euler_steps,
    latent_row,
    noise_dim,
    policy_device,
)
from frtc_train.recipe.validate_section import RTC_BETA
from frtc_train.runtime.inputs import (
    check_actions,
    check_frame,
    check_images,
    check_state,
    check_task,
    count,
)
from frtc_train.runtime.modes import ADAPTER_MODES, RUNTIME_MODES, SHIFTED_MODES
from frtc_train.runtime.reveal import Reveal, apply_reveals
from frtc_train.runtime.rtc import prefix_weights, rtc_sample

RENAME_KEYS = ("camera_rename", "unfed_cameras")  # what a rename_map sets in an encoder identity


class NonFiniteChunkError(FrtcUserError):
    """The policy produced a NaN or infinite action (a broken checkpoint or dtype): the chunk
    is not returned, so no such target reaches a robot."""


@dataclass
class Plan:
    """One chunk from :meth:`FutureRTCRuntime.next_chunk`.

    actions: ``[H - shift, A]`` float64, row 0 = the action for the handoff step ``h``
    latents: camera -> ``[1, T, D]`` the latents the policy was conditioned on
    state: ``[S]`` the state the policy was conditioned on
    shift: rows of the policy chunk dropped from its front (0 or ``d``)
    observed: camera -> ``[1, T, D]`` the latents of the captured (stale) frame itself, what
        ``latents`` replaced in the predicting modes (empty for a plan without an encoder)
    """

    actions: np.ndarray
    latents: Latents
    state: np.ndarray
    shift: int
    observed: Latents = field(default_factory=dict)


@dataclass
class ChunkRequest:
    """One chunk to compute (the arguments of :meth:`FutureRTCRuntime.next_chunk`).

    images: policy camera key -> uint8 ``[H, W, 3]`` (the observation of step ``g``)
    state: ``[S]``; committed: ``[d, A]``; pending: ``[m, A]`` or None (``rtc``)
    latents: camera -> ``[1, T, D]`` instead of encoding ``images``; task: the instruction
    reveal: validation only: true inputs that replace the adapter's predictions
    (:mod:`frtc_train.runtime.reveal`)
    """

    images: dict[str, np.ndarray]
    state: np.ndarray
    committed: np.ndarray
    pending: np.ndarray | None = None
    latents: Latents | None = None
    task: str | None = None
    reveal: Reveal | None = None

    def batch_key(self) -> tuple[int, int, str | None]:
        """Requests with the same key are computed in one batch (same ``d``, ``m`` and task)."""
        pending = -1 if self.pending is None else len(self.pending)
        return len(self.committed), pending, self.task


@dataclass
class EpisodeState:
    """What a runtime keeps per episode: its flow-noise generator and its first latent."""

    generator: torch.Generator
    z_init: Latents | None = None  # camera -> [1, T, D], the adapter's z[0]


def window_problem(
    mode: str, chunk: int, execute: int, delay: int, *, name: str | None = None
) -> str | None:
    """Why runtime ``mode`` cannot execute ``K = execute`` actions of an ``H = chunk`` chunk at
    delay ``d`` (``A[d:d+K]`` for :data:`SHIFTED_MODES`, ``A[0:K]`` otherwise), or None;
    ``name``: the mode the user named (``te`` and ``sync`` run on other runtime modes)."""
    shift = delay if mode in SHIFTED_MODES else 0
    if shift + execute <= chunk:
        return None
    shown = name or mode
    if shift:
        return (
            f"mode {shown} executes A[{shift}:{shift + execute}] at d = {delay} but the "
            f"policy's chunk has only {chunk} actions; lower --execute or the delay "
            f"(K + d <= {chunk})"
        )
    return (
        f"mode {shown} executes A[0:{execute}] but the policy's chunk has only {chunk} actions; "
        f"lower --execute to at most {chunk}"
    )


class FutureRTCRuntime:
    """Aligns a frozen policy's chunks to execution time under an inference delay of ``d`` steps.

    ``policy``: a :class:`~frtc_train.policies.base.FrozenPolicy`; ``adapter``: an exported
    :class:`~frtc_train.adapter.FutureRTCAdapter` (needed by ``futurertc`` and ``scm``; its
    roll-forward serves ``vlash``); ``execute``: K actions per chunk; ``delay``: d steps;
    ``noise_scale``: the flow's initial noise is ``noise_scale * N(0, I)`` (1: the policy's own
    sampling; 0: deterministic chunks, the same inputs give the same chunk).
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
        noise_scale: float = 1.0,
    ) -> None:
        if mode not in RUNTIME_MODES:
            raise FrtcUserError(f"unknown runtime mode '{mode}'; choose one of {RUNTIME_MODES}")
        self.policy, self.adapter, self.mode = policy, adapter, mode
        self.execute, self.delay = count("execute (K)", execute, 1), count("delay (d)", delay, 0)
        self.steps = euler_steps(policy, steps)
        self.rtc_beta = float(rtc_beta)
        self.noise_scale = float(noise_scale)
        self.rollforward = rollforward or (adapter.rollforward if adapter is not None else None)
        self.device = policy_device(policy)
        if adapter is not None:  # it computes in float32 (a .half() copy would fail each chunk)
            adapter.to(self.device, torch.float32).eval().requires_grad_(False)
        self._check()
        self.noise_dim = noise_dim(policy)
        self.episode = EpisodeState(_generator(seed))

    def _check(self) -> None:
        h, k, d = self.policy.chunk_size, self.execute, self.delay
        if k < 1 or d < 0:
            raise FrtcUserError(f"execute (K) must be >= 1 and delay (d) >= 0, got {k} and {d}")
        if not (math.isfinite(self.rtc_beta) and self.rtc_beta >= 0):
            raise FrtcUserError(
                f"rtc_beta (RTC's guidance clip, --rtc-beta) must be a number >= 0, got "
                f"{self.rtc_beta:g}; leave it out for Black et al.'s {RTC_BETA:g}"
            )
        if not 0.0 <= self.noise_scale <= 10.0:
            raise FrtcUserError(
                f"noise scale must be in [0, 10] (1: the policy's own sampling), got "
                f"{self.noise_scale:g}"
            )
        problem = window_problem(self.mode, h, k, d)
        if problem:
            raise FrtcUserError(problem)
        if self.mode in ADAPTER_MODES and self.adapter is None:
            raise FrtcUserError(f"mode {self.mode} needs an adapter; pass the exported adapter")
        if self.mode == "vlash" and self.rollforward is None:
            raise FrtcUserError("mode vlash needs a roll-forward (pass an adapter or rollforward=)")
        self._check_widths()
        if self.adapter is not None:
            self._check_rename_map()
            missing = [c for c in self.adapter.config.camera_keys if c not in self.policy.cameras]
            if missing:
                raise FrtcUserError(
                    f"the adapter predicts camera '{missing[0]}', which the policy does not use "
                    f"(it uses {', '.join(self.policy.cameras)}); pair it with its own policy"
                )
            predicted = self.adapter.config.camera_keys
            unpredicted = [c for c in self.policy.cameras if c not in predicted]
            if unpredicted and self.mode != "scm":  # scm feeds every stale latent by design
                raise FrtcUserError(
                    f"mode {self.mode}: the policy reads camera '{unpredicted[0]}', which the "
                    f"adapter does not predict (it predicts "
                    f"{', '.join(predicted)}), so that camera would see "
                    "its stale latent; pair the adapter with the policy it was trained for"
                )
            self._check_encoder()
            declared = declared_latent_shape(self.policy)
            if declared is not None:
                self._check_latent_shapes(dict.fromkeys(self.adapter.config.camera_keys, declared))
            if d > self.adapter.config.d_max:
                raise FrtcUserError(
                    f"delay {d} is above the adapter's d_max ({self.adapter.config.d_max}); "
                    f"run it at delays up to {self.adapter.config.d_max} or train the adapter "
                    "with a larger d_max"
                )

    def _check_widths(self) -> None:
        """Refuse an adapter or roll-forward laid out for another policy's state, actions or
        chunk (naming both sizes)."""
        p = self.policy
        sizes = []
        if self.adapter is not None:
            c = self.adapter.config
            sizes += [("the adapter", "state", c.state_dim, p.state_dim)]
            sizes += [("the adapter", "action", c.action_dim, p.action_dim)]
            if c.chunk_size is not None:  # recorded by adapters trained since it was added
                sizes += [("the adapter", "chunk", c.chunk_size, p.chunk_size)]
        if self.rollforward is not None:
            rf = self.rollforward
            sizes += [("the roll-forward", "state", rf.state_dim, p.state_dim)]
            sizes += [("the roll-forward", "action", rf.action_dim, p.action_dim)]
        for who, what, theirs, ours in sizes:
            if int(theirs) != int(ours):
                unit = "actions" if what == "chunk" else "values"
                raise FrtcUserError(
                    f"{who} was built for {what}s of {theirs} {unit} but the policy's {what}s "
                    f"have {ours}; pair the adapter with the policy it was trained for"
                )

    def _check_rename_map(self) -> None:
        """Refuse an adapter trained on latents read under another camera rename map than the
        policy's, naming the ``rename_map`` option that pairs them (the camera and encoder
        checks would refuse it too, but as another policy's adapter)."""
        assert self.adapter is not None
        trained = self.adapter.config.encoder_identity()
        own = getattr(self.policy, "encoder_identity", None)
        if trained is None or own is None:
            return  # an adapter exported before identities were recorded, or a bare policy
        served = own()
        unmapped = [
            replace(i, config={k: v for k, v in i.config.items() if k not in RENAME_KEYS})
            for i in (trained, served)
        ]
        if identity_differences(*unmapped) or not identity_differences(trained, served):
            return  # the same encoder, or another one: the encoder check says what differs
        trained_map = json.dumps(dict(trained.config.get("camera_rename") or {}))
        served_map = json.dumps(dict(served.config.get("camera_rename") or {}))
        raise FrtcUserError(
            f"the adapter was trained on latents whose cameras were read with rename_map "
            f"{trained_map} but the policy reads them with {served_map}; give the policy "
            f"--option rename_map='{trained_map}' (serve, validate; policy.options in a recipe: "
            "its latent cache's map, and a client rename_map then maps the robot's cameras onto "
            "its keys) or retrain the adapter on a cache made with the map to use"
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

    def _check_latent_shapes(self, shapes: dict[str, list[int]]) -> None:
        """Refuse an adapter whose latent grid or width is not the policy's: ``shapes`` maps a
        camera to its ``[T, D]`` latents (declared by the policy's encoder or encoded). Only
        the encoder identity would catch it otherwise, and an adapter exported without one
        would run the first chunk (``d = 0`` skips it) and fail every chunk after."""
        if self.adapter is None:
            return
        for layout in self.adapter.config.cameras:
            shape = shapes.get(layout.key)
            if shape is not None and list(shape) != [layout.tokens, layout.dim]:
                raise FrtcUserError(
                    f"mode {self.mode}: the adapter was trained on latents of camera "
                    f"'{layout.key}' of shape [{layout.tokens}, {layout.dim}] (a "
                    f"{layout.grid[0]}x{layout.grid[1]} grid of width {layout.dim}) but the "
                    f"policy's encoder gives {list(shape)}; pair the adapter with the policy "
                    "whose latents it was trained on"
                )

    # -- episode ---------------------------------------------------------------------------
    def reset(self, images: dict[str, np.ndarray] | None = None, seed: int | None = None) -> None:
        """Start an episode: ``images`` is its first frame (the adapter's ``z[0]``).

        Without ``images`` the first :meth:`next_chunk` call's frame is taken as ``z[0]``.
        ``seed`` reseeds the flow noise (the same seed gives the same noise sequence).
        """
        generator = self.episode.generator if seed is None else _generator(seed)
        z_init = self.encode(images) if images is not None else None
        self.episode = EpisodeState(generator, z_init)

    def start_episodes(
        self, first_frames: list[dict[str, np.ndarray]], seeds: list[int]
    ) -> list[EpisodeState]:
        """The states of episodes run side by side (:meth:`next_chunks`), one per first frame
        and noise seed; the runtime's own episode (:meth:`reset`) is left alone."""
        z = self.encode_many(first_frames)
        return [EpisodeState(_generator(seed), latent_row(z, i)) for i, seed in enumerate(seeds)]

    @torch.no_grad()
    def encode(self, images: dict[str, np.ndarray]) -> Latents:
        """uint8 ``[H, W, 3]`` per policy camera key -> latents ``[1, T, D]`` per camera."""
        return self.encode_many([images])

    @torch.no_grad()
    def encode_many(self, frames: list[dict[str, np.ndarray]]) -> Latents:
        """``B`` observations (uint8 ``[H, W, 3]`` per camera key) -> latents ``[B, T, D]``."""
        given = [check_images(images, self.policy.cameras) for images in frames]
        batch = {}
        for key in self.policy.cameras:
            missing = [images for images in given if key not in images]
            if missing:
                got = ", ".join(missing[0]) or "no camera"
                raise FrtcUserError(
                    f"the policy needs camera '{key}' (got {got}); pass a frame for every camera "
                    f"the policy reads ({', '.join(self.policy.cameras)})"
                )
            shown = [check_frame(key, images[key]) for images in given]
            sizes = {f.shape for f in shown}
            if len(sizes) > 1:
                raise FrtcUserError(
                    f"camera '{key}': frames of different sizes {sorted(sizes)} in one batch; "
                    "give every episode's camera the same size"
                )
            batch[key] = torch.from_numpy(np.stack(shown)).to(self.device)
        latents = self.policy.encode(batch)
        self._check_latent_shapes({k: list(v.shape[1:]) for k, v in latents.items()})
        return latents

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
        reveal: Reveal | None = None,
    ) -> Plan:
        """The chunk for execution from the handoff step on.

        ``images``/``state`` ``[S]``: the observation of step ``g``; ``committed`` ``[d, A]``: the
        actions executed during steps ``g..h-1`` (``d`` may be 0, at most the adapter's d_max);
        ``pending`` ``[m, A]``: the previous plan's actions after those (used by ``rtc``).
        ``latents`` (camera -> ``[1, T, D]``) skips encoding ``images``. ``task``: the language
        instruction for this chunk (None: the policy's default instruction). ``reveal``:
        validation only, true inputs in place of the adapter's predictions.
        """
        request = ChunkRequest(images, state, committed, pending, latents, task, reveal)
        return self.next_chunks([request], [self.episode])[0]

    def next_chunks(self, requests: list[ChunkRequest], episodes: list[EpisodeState]) -> list[Plan]:
        """:meth:`next_chunk` for ``B`` episodes at once (``episodes[i]`` is request ``i``'s,
        from :meth:`start_episodes`); requests with the same :meth:`ChunkRequest.batch_key`
        share one policy call. Row ``i`` equals a call for request ``i`` alone up to float
        rounding (batched matrix products may round differently in the last bit)."""
        if len(requests) != len(episodes):
            raise ValueError(f"{len(requests)} requests for {len(episodes)} episodes")
        requests = [self._checked(r) for r in requests]
        groups: dict[tuple[int, int, str | None], list[int]] = {}
        for i, request in enumerate(requests):
            groups.setdefault(request.batch_key(), []).append(i)
        plans: list[Plan | None] = [None] * len(requests)
        for rows in groups.values():
            batch = self._plan_batch([requests[i] for i in rows], [episodes[i] for i in rows])
            for i, plan in zip(rows, batch, strict=True):
                plans[i] = plan
        return [plan for plan in plans if plan is not None]

    def _checked(self, request: ChunkRequest) -> ChunkRequest:
        """``request`` with its state ``[S]``, committed ``[d, A]`` and pending ``[m, A]``
        checked (float32 numpy), and its delay ``d = len(committed)`` within what the mode and
        the adapter can serve."""
        p = self.policy
        state = check_state(request.state, p.state_dim)
        committed = check_actions("committed", request.committed, p.action_dim)
        pending = request.pending
        if pending is not None:
            pending = check_actions("pending", pending, p.action_dim)
        self._check_delay(len(committed))
        task = check_task(request.task)
        return replace(request, state=state, committed=committed, pending=pending, task=task)

    def _check_delay(self, d: int) -> None:
        """Refuse a call's delay (its committed actions) that the mode cannot serve."""
        if d == 0:
            return  # the observation is used as given
        adapter = self.adapter if self.mode in ADAPTER_MODES else None
        if adapter is not None and d > adapter.config.d_max:
            raise FrtcUserError(
                f"{d} committed actions (delay d = {d}) is above the adapter's d_max "
                f"({adapter.config.d_max}); pass at most {adapter.config.d_max} or train the "
                "adapter with a larger d_max"
            )
        if self.mode in SHIFTED_MODES and d + self.execute > self.policy.chunk_size:
            raise FrtcUserError(
                f"mode {self.mode} drops the first d = {d} of the policy's "
                f"{self.policy.chunk_size} actions, leaving fewer than execute (K) = "
                f"{self.execute}; pass at most {self.policy.chunk_size - self.execute} committed "
                "actions"
            )

    def _plan_batch(self, requests: list[ChunkRequest], episodes: list[EpisodeState]) -> list[Plan]:
        """Requests that share ``d``, the pending length and the task, as one batch."""
        first = requests[0]
        extra = {} if first.task is None else {"task": first.task}
        z = self._latents(requests)
        for i, episode in enumerate(episodes):
            if episode.z_init is None:
                episode.z_init = latent_row(z, i)
        states = np.stack([r.state for r in requests])  # checked: [S] and [d, A] float32
        s = torch.from_numpy(states).to(self.device)
        acts = np.stack([r.committed for r in requests])
        z_used, s_used = self._condition(z, s, acts, episodes)
        if first.reveal is not None:
            reveals = [r.reveal for r in requests if r.reveal is not None]
            if len(reveals) != len(requests):
                raise ValueError("a batch mixes revealed and plain requests")
            z_used, s_used = apply_reveals(reveals, z_used, s_used)
        noise = torch.cat([
            torch.randn((1, self.policy.chunk_size, self.noise_dim), generator=e.generator)
            for e in episodes
        ]).to(self.device) * self.noise_scale  # fmt: skip
        d = acts.shape[1]
        pending = [r.pending for r in requests]
        if self._guides(d, pending):
            chunk = self._guided(z_used, s_used, noise, acts, pending, first.task)
        else:
            chunk = self.policy.sample(z_used, s_used, noise, self.steps, **extra)
        shift = d if self.mode in SHIFTED_MODES else 0
        actions = chunk.double().cpu().numpy()[:, shift:]
        if not np.isfinite(actions).all():
            raise NonFiniteChunkError(
                f"mode {self.mode}: the policy returned a non-finite action (NaN or inf) in "
                "its chunk; nothing was returned (check the checkpoint and its dtype)"
            )
        used = s_used.double().cpu().numpy()
        return [
            Plan(
                actions=actions[i],
                latents=latent_row(z_used, i),
                state=used[i],
                shift=shift,
                observed=latent_row(z, i),
            )
            for i in range(len(requests))
        ]

    def _latents(self, requests: list[ChunkRequest]) -> Latents:
        """The requests' latents ``[B, T, D]`` per camera (encoding those not given)."""
        todo = [r.images for r in requests if r.latents is None]
        encoded = self.encode_many(todo) if todo else {}
        rows, n = [], 0
        for r in requests:
            if r.latents is not None:
                self._check_latent_shapes({k: list(v.shape[1:]) for k, v in r.latents.items()})
                rows.append(r.latents)
            else:
                rows.append(latent_row(encoded, n))
                n += 1
        return {k: torch.cat([row[k] for row in rows]) for k in rows[0]}

    @torch.no_grad()
    def _condition(
        self, z: Latents, s: torch.Tensor, acts: np.ndarray, episodes: list[EpisodeState]
    ) -> tuple[Latents, torch.Tensor]:
        """The pair the policy sees for this mode (stale pair when nothing is committed);
        ``z`` ``[B, T, D]`` per camera, ``s`` ``[B, S]``, ``acts`` ``[B, d, A]``."""
        b, d = acts.shape[:2]
        if d == 0 or self.mode in ("stale", "naive_async", "rtc"):
            return z, s
        a = torch.from_numpy(acts).to(self.device)
        mask = torch.ones(b, d, dtype=torch.bool, device=self.device)
        if self.mode == "vlash":
            assert self.rollforward is not None
            return z, self.rollforward.roll(s.float(), a, mask).float()
        assert self.adapter is not None
        keys = self.adapter.config.camera_keys
        z_init = {k: torch.cat([_first_latent(e)[k] for e in episodes]) for k in keys}
        out = self.adapter(
            {k: z[k] for k in keys}, z_init, s, a, mask,
            torch.full((b,), d, device=self.device),
        )  # fmt: skip
        s_hat = out.s_hat.float()
        if self.mode == "scm":
            return z, s_hat
        return {k: out.z_hat[k] if k in out.z_hat else z[k] for k in z}, s_hat

    def _guides(self, d: int, pending: list[np.ndarray | None]) -> bool:
        """Whether this batch is sampled with RTC's guidance (``rtc``: something committed;
        ``futurertc_rtc``: something of the previous plan left past the handoff)."""
        if self.mode == "rtc":
            return d > 0
        if self.mode == "futurertc_rtc":
            return d > 0 and pending[0] is not None and len(pending[0]) > 0
        return False

    def _guided(
        self,
        z: Latents,
        s: torch.Tensor,
        noise: torch.Tensor,
        committed: np.ndarray,
        pending: list[np.ndarray | None],
        task: str | None = None,
    ) -> torch.Tensor:
        """RTC: inpaint ``committed`` ``[B, d, A]`` (+ decaying ``pending``) at the chunk's
        front (every row has the same ``d`` and pending length). ``futurertc_rtc``: the chunk
        starts at the handoff, so only ``pending`` is inpainted, with decaying weights."""
        h, a = self.policy.chunk_size, self.policy.action_dim
        frozen = committed.shape[1] if self.mode == "rtc" else 0  # rows before the handoff
        targets, known = [], 0
        for done, rest in zip(committed, pending, strict=True):
            previous = np.concatenate([done[:frozen], *([] if rest is None else [rest])], 0)
            previous = np.asarray(previous, np.float32).reshape(-1, a)[:h]
            known = previous.shape[0]
            targets.append(np.concatenate([previous, np.repeat(previous[-1:], h - known, 0)], 0))
        target_t = torch.from_numpy(np.stack(targets)).to(self.device)
        weights = prefix_weights(h, frozen, known)
        flow_target = self.policy.to_policy_actions(target_t)
        return rtc_sample(
            self.policy, z, s, noise, self.steps, flow_target, weights, self.rtc_beta, task=task
        )


def _generator(seed: object) -> torch.Generator:
    """The flow-noise generator of ``seed`` (a whole number >= 0, as numpy's seeds are)."""
    return torch.Generator().manual_seed(count("seed", seed, 0, ""))


def declared_latent_shape(policy: FrozenPolicy) -> list[int] | None:
    """``[T, D]``: the latents the policy's encoder gives every camera, where the policy
    exposes its :class:`~frtc_data.encoders.base.FrozenEncoder` as ``encoder`` (the LeRobot
    backends); None where it does not (its first encoded frame tells)."""
    encoder = getattr(policy, "encoder", None)
    grid, dim = getattr(encoder, "grid", None), getattr(encoder, "dim", None)
    if not isinstance(grid, (tuple, list)) or len(grid) != 2 or not isinstance(dim, int):
        return None
    return [int(grid[0]) * int(grid[1]), dim]


def _first_latent(episode: EpisodeState) -> Latents:
    """The episode's ``z[0]`` (set by its first frame or its first chunk)."""
    if episode.z_init is None:
        raise ValueError("the episode has no first latent: start it with images")
    return episode.z_init
