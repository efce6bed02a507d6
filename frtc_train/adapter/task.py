"""Kind ``adapter``: latent cache + DelaySampler + FutureRTCAdapter + losses (+ frozen policy)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from frtc_data.cache.format import LatentCache
from frtc_data.cache.stats import nonfinite
from frtc_data.encoders.identity import mismatch_message
from frtc_data.errors import FrtcUserError
from frtc_data.sampler import DelaySampler
from frtc_data.sampler_dataset import DelayBatches
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.adapter.action_space import check_rollforward
from frtc_train.adapter.losses import LossWeights, adapter_loss, require_readout
from frtc_train.adapter.metrics import DelayMetrics
from frtc_train.adapter.normalization import StateTuples
from frtc_train.adapter.options import AdapterTaskOptions, FrozenPolicyConfig
from frtc_train.policies.base import FrozenPolicy, build_policy
from frtc_train.trainer.split import split_episodes
from frtc_train.trainer.task import Batch, TaskContext, register_task, to_device


def state_tuples(
    cache: LatentCache, d_max: int, episodes: list[int] | None, samples: int = 4096, seed: int = 0
) -> StateTuples:
    """``samples`` delay tuples of ``episodes`` (the states and actions only, float64): what the
    adapter's normalisation statistics and a ``gain: auto`` roll-forward are measured on."""
    sampler = DelaySampler(cache, d_max=d_max, chunk_size=1, episodes=episodes, seed=seed)
    idx = sampler.indices(samples, step=0)
    return StateTuples(
        s_g=torch.from_numpy(np.asarray(cache.state[idx.stale_row], np.float64)),
        s_h=torch.from_numpy(np.asarray(cache.state[idx.future_row], np.float64)),
        committed=torch.from_numpy(np.asarray(cache.action[idx.committed_rows], np.float64)),
        mask=torch.from_numpy(idx.committed_mask),
    )


def camera_key(cache: LatentCache, name: str) -> str:
    """A cache camera key from a key or a short name (``front`` -> ``observation.images.front``)."""
    if name in cache.cameras:
        return name
    matches = [k for k in cache.cameras if k.rsplit(".", 1)[-1] == name]
    if len(matches) == 1:
        return matches[0]
    cache.camera(name)  # raises the cache's clear error (lists its cameras)
    raise FrtcUserError(f"camera '{name}' matches several cache cameras: {', '.join(matches)}")


def step_seed(seed: int, rank: int, step: int) -> int:
    """A 63-bit seed for the loss noise of one step (the same on resume)."""
    return int(np.random.SeedSequence([seed, rank, step]).generate_state(2, np.uint64)[0] >> 1)


def load_frozen_policy(config: FrozenPolicyConfig, device: torch.device) -> FrozenPolicy | None:
    """The frozen policy of ``L_policy`` (None without a backend)."""
    if config.backend is None:
        return None
    options = dict(config.options)
    options.setdefault("device", str(device))
    assert config.checkpoint is not None
    return build_policy(config.backend, Path(config.checkpoint).expanduser(), **options)


class AdapterTask:
    """Trains a :class:`FutureRTCAdapter` on delay-augmented tuples of a latent cache."""

    def __init__(
        self,
        adapter: FutureRTCAdapter,
        sampler: DelaySampler,
        *,
        batch_size: int,
        weights: LossWeights,
        policy: FrozenPolicy | None = None,
        eval_sampler: DelaySampler | None = None,
        eval_batches: int = 8,
        eval_batch_size: int = 64,
        num_workers: int = 0,
        device: torch.device | None = None,
    ) -> None:
        self.model: nn.Module = adapter
        self.adapter = adapter
        self.sampler = sampler
        self.batch_size = batch_size
        self.weights = weights
        self.policy = policy
        if weights.readout > 0:
            require_readout(policy)  # refused before training, not at its first step
        self.eval_sampler = eval_sampler
        self.eval_batches, self.eval_batch_size = eval_batches, eval_batch_size
        self.num_workers = num_workers
        self.device = device or torch.device("cpu")
        self._loader: Any = None

    def batches(self, start_step: int) -> Iterator[Batch]:
        """Batch ``n`` is ``sampler.draw(batch_size, n)`` (workers when ``num_workers > 0``)."""
        if self.num_workers == 0:
            return (self.sampler.draw(self.batch_size, n) for n in _count(start_step))
        s = self.sampler
        dataset = DelayBatches(
            s.cache.root, batch_size=self.batch_size, d_max=s.d_max, chunk_size=s.chunk_size,
            epoch=s.epoch, start_step=start_step, episodes=s.episodes, seed=s.seed,
            rank=s.rank, world_size=s.world_size, cameras=s.cameras,
            latent_output=s.latent_output,
        )  # fmt: skip
        self._loader = DataLoader(
            dataset, batch_size=None, num_workers=self.num_workers,
            pin_memory=self.device.type == "cuda", prefetch_factor=2, persistent_workers=False,
        )  # fmt: skip
        return iter(self._loader)

    def loss(self, forward: nn.Module, batch: Batch, step: int) -> dict[str, torch.Tensor]:
        """``adapter_loss`` of one batch; the L_policy noise is seeded by ``(seed, rank, step)``."""
        self.sampler.step = step + 1
        batch = float_latents(batch)
        out = forward(
            batch["z_stale"], batch["z_init"], batch["s_stale"], batch["actions_committed"],
            batch["committed_mask"], batch["delay"],
        )  # fmt: skip
        generator = None
        if self.policy is not None and self.weights.policy > 0:
            generator = torch.Generator().manual_seed(
                step_seed(self.sampler.seed, self.sampler.rank, step)
            )
        return adapter_loss(self.adapter, out, batch, self.weights, self.policy, generator)

    @torch.no_grad()
    def evaluate(self, step: int) -> list[dict[str, Any]]:
        """Per-delay held-out errors of ``z_hat`` vs ``z_stale`` and ``s_hat`` vs ``s~``.

        The same held-out tuples at every ``step`` (fixed seed, batches ``0..n-1``).
        """
        del step
        if self.eval_sampler is None:
            return []
        readout = getattr(self.policy, "readout", None)  # the demo policy's keypoints + pooled
        metrics = DelayMetrics(self.adapter.config.d_max, readout)
        for n in range(self.eval_batches):
            drawn = self.eval_sampler.draw(self.eval_batch_size, n, 0)
            batch = float_latents(to_device(drawn, self.device))
            metrics.add(self.adapter, self.adapter.predict(batch), batch)
        return metrics.rows()

    def export(self, folder: Path) -> None:
        """``FutureRTCAdapter.save_pretrained(folder)``."""
        self.adapter.save_pretrained(folder)

    def state_dict(self) -> dict[str, Any]:
        """The training sampler's position, and the cameras (resolved keys, in the adapter's
        slot order) the weights are learnt for."""
        return {"sampler": self.sampler.state_dict(), "cameras": list(self.sampler.cameras)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue the sampler stream (saved by rank 0; this rank keeps its own shard).

        A checkpoint learnt for other cameras, or the same ones in another order, is refused:
        its tensors would load (the same shapes) into the wrong camera slots.
        """
        saved = state.get("cameras")  # None: a checkpoint written before they were recorded
        if saved is not None and list(saved) != list(self.sampler.cameras):
            raise FrtcUserError(
                f"the checkpoint's weights were learnt for the cameras {list(saved)} in that "
                f"order, not {list(self.sampler.cameras)} (data.cameras): resume with the "
                "recipe it was trained with, or train into another output_dir"
            )
        self.sampler.load_state_dict({**state["sampler"], "rank": self.sampler.rank})

    def close(self) -> None:
        """Drop the data loader (its workers exit)."""
        self._loader = None


def float_latents(batch: Batch) -> Batch:
    """Latents stored as float16/bfloat16 (``latent_output="native"``) -> float32, in place."""
    for key in ("z_stale", "z_future", "z_init"):
        batch[key] = {k: v.float() for k, v in batch[key].items()}
    return batch


def _count(start: int) -> Iterator[int]:
    n = start
    while True:
        yield n
        n += 1


@register_task("adapter", AdapterTaskOptions)
def build_adapter_task(options: AdapterTaskOptions, context: TaskContext) -> AdapterTask:
    """Open the cache, split episodes, build the adapter, samplers and frozen policy."""
    data = options.data
    cache = LatentCache(Path(data.cache).expanduser())
    episodes = [e.index for e in cache.manifest.episodes]
    train_eps, eval_eps = split_episodes(episodes, data.eval_episodes, f"the cache {cache.root}")
    cameras = [camera_key(cache, c) for c in data.cameras] if data.cameras else cache.cameras
    check_finite_columns(cache)
    model = asdict(options.adapter)
    rollforward = model.pop("rollforward")
    check_rollforward(cache.manifest.robot_type, data.action_space, str(rollforward.get("mode")))
    adapter = FutureRTCAdapter.for_cache(
        cache, d_max=data.d_max, rollforward=rollforward, cameras=cameras,
        tuples=state_tuples(cache, data.d_max, train_eps), episodes=train_eps, **model,
    )  # fmt: skip
    policy = load_frozen_policy(options.policy, context.device)
    _check_policy(policy, options, cameras)
    if policy is not None:  # the runtime refuses a policy with another chunk (None: no policy)
        adapter.config.chunk_size = int(policy.chunk_size)
    _check_widths(cache, policy, options.policy.checkpoint)
    _check_encoder(cache, policy, options.policy)
    # on CUDA, latents travel in their stored 16-bit dtype and become float32 on the device
    latent_output = "native" if context.device.type == "cuda" else "float32"
    sampler = DelaySampler(
        cache, d_max=data.d_max, chunk_size=data.chunk_size, episodes=train_eps,
        seed=context.seed, rank=context.rank, world_size=context.world_size, cameras=cameras,
        latent_output=latent_output,
    )  # fmt: skip
    eval_sampler = None
    if eval_eps:
        try:
            eval_sampler = DelaySampler(
                cache, d_max=data.d_max, chunk_size=data.chunk_size, episodes=eval_eps,
                seed=options.eval.seed, cameras=cameras, latent_output=latent_output,
            )  # fmt: skip
        except FrtcUserError as err:
            shown = ", ".join(str(e) for e in eval_eps[:5]) + (", …" if len(eval_eps) > 5 else "")
            raise FrtcUserError(
                f"the held-out episodes ({shown}; data.eval_episodes): {err}, or hold out "
                "longer episodes"
            ) from err
    return AdapterTask(
        adapter, sampler, batch_size=context.batch_size, weights=options.loss, policy=policy,
        eval_sampler=eval_sampler, eval_batches=options.eval.batches,
        eval_batch_size=options.eval.batch_size, num_workers=context.num_workers,
        device=context.device,
    )  # fmt: skip


def check_finite_columns(cache: LatentCache) -> None:
    """A cache whose state or action holds NaN or inf cannot be trained on (its statistics and
    every loss become NaN): refuse it, naming the first bad value."""
    for name, column in (("state", cache.state), ("action", cache.action)):
        bad = nonfinite(column)
        if bad is None:
            continue
        raise FrtcUserError(
            f"the latent cache {cache.root} holds {bad.count} non-finite {name} values "
            f"(the first: episode {int(cache.episode_index[bad.row])}, frame "
            f"{int(cache.frame_index[bad.row])}, dimension {bad.dim}); fix or drop those episodes "
            "in the dataset (LeRobot's delete_episodes) and cache it again"
        )


def _check_widths(cache: LatentCache, policy: FrozenPolicy | None, checkpoint: object) -> None:
    """The cache's state and action widths are the frozen policy's (0: not recorded)."""
    if policy is None:
        return
    for what, ours, theirs in (
        ("state", cache.manifest.state_dim, policy.state_dim),
        ("action", cache.manifest.action_dim, policy.action_dim),
    ):
        if ours and theirs and ours != theirs:
            raise FrtcUserError(
                f"the latent cache {cache.root} has {what} width {ours} but the frozen policy "
                f"({checkpoint}) reads {theirs}: cache the dataset the policy was trained on, or "
                f"pick its {what} column with frtc-data cache-latents --{what}-key"
            )


def _check_encoder(
    cache: LatentCache, policy: FrozenPolicy | None, config: FrozenPolicyConfig
) -> None:
    """The cache's latents must come from the configured policy's own encoder."""
    own = getattr(policy, "encoder_identity", None)
    if own is None:
        return
    message = mismatch_message(
        f"latent cache {cache.root}", cache.manifest.encoder,
        f"policy.checkpoint {config.checkpoint}", own(),
        f"rebuild the cache with 'frtc-data cache-latents --encoder {config.backend} "
        f"--checkpoint {config.checkpoint}' (with the --option values of policy.options that "
        "change latents, such as rename_map) or point data.cache at that policy's cache",
    )  # fmt: skip
    if message is not None:
        raise FrtcUserError(message)


def _check_policy(
    policy: FrozenPolicy | None, options: AdapterTaskOptions, cameras: list[str]
) -> None:
    """The frozen policy must exist for L_policy and agree with the data layout."""
    if policy is None:
        if options.loss.policy > 0:
            raise FrtcUserError(
                f"loss.policy is {options.loss.policy} but no frozen policy is configured; set "
                "policy.backend and policy.checkpoint, or loss.policy=0"
            )
        return
    missing = [c for c in policy.cameras if c not in cameras]
    if missing:
        raise FrtcUserError(
            f"the frozen policy needs camera '{missing[0]}', which the adapter does not predict "
            f"(data.cameras: {', '.join(cameras)}); add it to data.cameras"
        )
    if policy.chunk_size != options.data.chunk_size:
        raise FrtcUserError(
            f"data.chunk_size is {options.data.chunk_size} but the frozen policy's chunk size is "
            f"{policy.chunk_size}; set data.chunk_size={policy.chunk_size}"
        )
