"""Kind ``policy``: train the demo flow-matching policy on a converted LeRobot dataset.

A batch holds ``B`` random frames ``t`` of the training episodes: uint8 images per camera
(optionally shifted by a few pixels), the state ``s[t]``, the chunk ``a[t .. t + H - 1]``
(the last action repeats past an episode's end), the flow noise and times, and the auxiliary
targets. Batch ``n`` is a pure function of ``(seed, rank, n)``.

Loss (flow time as LeRobot/openpi, tau = 1 noise): with ``A_rel' = to_flow(chunk) - S'``
(see :mod:`frtc_train.policies.demo_policy.model`), ``x = tau * eps + (1 - tau) * A_rel'`` and the
network's relative velocity ``v``, ``L_flow = |v - (eps - A_rel')|^2``; plus
``aux * |aux_hat - (y - mu) / sigma|^2`` on the auxiliary targets.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from frtc_data.encoders.demo import DemoEncoderConfig
from frtc_train.policies.demo_policy.data import (
    ACTION_KEY,
    STATE_KEY,
    PolicyData,
    load_policy_data,
)
from frtc_train.policies.demo_policy.model import (
    DemoPolicyConfig,
    DemoPolicyNet,
    euler_sample,
    save_demo_policy,
)
from frtc_train.recipe.schema import HeldOutConfig
from frtc_train.recipe.typed import RecipeError, expand_home
from frtc_train.trainer.split import split_episodes
from frtc_train.trainer.task import Batch, TaskContext, register_task, to_device

CONSTANT_STD = 1e-6  # a state column with a smaller std is constant (normalised with std 1)


@dataclass
class PolicyDataConfig:
    """Which dataset, cameras and auxiliary targets; the held-out split."""

    dataset: str  # local LeRobot v3 dataset folder (frtc-data convert --preset frtc-sim)
    cameras: list[str] | None = None  # camera keys (short or full); None: every video camera
    aux: list[str] = field(default_factory=lambda: ["goal", "puck"])  # sim targets; [] for none
    eval_episodes: int = 10  # the last N episodes are held out for evaluation
    max_episodes: int | None = None  # use only the first N episodes (None: all)
    shift: int = 0  # random image shift augmentation, pixels (0: off)
    state_key: str = STATE_KEY  # the feature read as the state (1-D float)
    action_key: str = ACTION_KEY  # the feature read as the action (1-D float)

    def __post_init__(self) -> None:
        self.dataset = expand_home(self.dataset)  # the resolved recipe.yaml holds it expanded
        if self.eval_episodes < 0 or self.shift < 0:
            raise RecipeError("data.eval_episodes and data.shift must be >= 0")
        if self.max_episodes is not None and self.max_episodes < 1:
            raise RecipeError(
                f"data.max_episodes must be >= 1, got {self.max_episodes}; null uses every episode"
            )


@dataclass
class PolicyModelConfig:
    """Encoder and head widths of the demo policy (shapes come from the dataset)."""

    chunk_size: int = 16  # H joint targets per chunk
    relative: bool = True  # flow over targets relative to the current joints
    image_size: list[int] = field(default_factory=lambda: [64, 64])  # encoder input [H, W]
    grid: list[int] = field(default_factory=lambda: [8, 8])  # latent token grid [gh, gw]
    dim: int = 64  # latent width D
    widths: list[int] = field(default_factory=lambda: [32, 64, 128])  # stride-2 conv widths
    keypoints: int = 32  # spatial-softmax keypoints per camera
    pooled: int = 32  # pooled feature width per camera
    context: int = 256  # context width
    hidden: int = 512  # flow MLP width
    depth: int = 3  # flow MLP hidden layers
    num_steps: int = 10  # Euler steps at inference

    def __post_init__(self) -> None:
        sizes = ("chunk_size", "dim", "keypoints", "pooled", "context", "hidden", "depth")
        for name in (*sizes, "num_steps"):
            if getattr(self, name) < 1:
                raise RecipeError(f"model.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("image_size", "grid"):
            value = getattr(self, name)
            if len(value) != 2 or min(value) < 1:
                raise RecipeError(f"model.{name} must be two positive integers [H, W], got {value}")
        if not self.widths or any(w < 8 or w % 8 for w in self.widths):
            raise RecipeError(
                f"model.widths must be one or more multiples of 8 (GroupNorm of 8 groups), got "
                f"{self.widths}"
            )
        feature = self.feature_map()
        if self.grid[0] > feature[0] or self.grid[1] > feature[1]:
            raise RecipeError(
                f"model.grid {self.grid} is finer than the encoder's feature map {feature} "
                f"(model.image_size {self.image_size} after {len(self.widths)} stride-2 convs, "
                "one per model.widths entry): tokens would repeat; use a grid of at most "
                f"{feature}, a larger image_size or fewer widths"
            )

    def feature_map(self) -> list[int]:
        """``[h, w]`` of the conv features before pooling (stride-2 convs halve, rounding up)."""
        return [math.ceil(n / 2 ** len(self.widths)) for n in self.image_size]


@dataclass
class PolicyLossConfig:
    """Weights of the loss terms."""

    aux: float = 1.0  # weight of the auxiliary target loss (0: off)

    def __post_init__(self) -> None:
        if self.aux < 0:
            raise RecipeError(f"loss.aux must be >= 0, got {self.aux}")


def policy_held_out() -> HeldOutConfig:
    """The policy's ``eval:`` defaults: 4 batches (of frames) per evaluation."""
    return HeldOutConfig(batches=4)


@dataclass
class PolicyTaskOptions:
    """Top-level sections of a ``kind: policy`` recipe."""

    data: PolicyDataConfig  # dataset, cameras, auxiliary targets, split, augmentation
    model: PolicyModelConfig = field(default_factory=PolicyModelConfig)  # widths
    loss: PolicyLossConfig = field(default_factory=PolicyLossConfig)  # term weights
    eval: HeldOutConfig = field(default_factory=policy_held_out)  # held-out metrics


def compute_stats(data: PolicyData, frames: np.ndarray, chunk: int, relative: bool) -> dict:
    """Normalisation statistics over ``frames``: state ``[S]``, flow ``[H, A]``, aux ``[K]``.

    A state column that never changes in training gets std 1, not ~0: a deployed robot whose
    value there drifts a little (a gripper held open in every demo) must not hand the
    network a normalised state in the thousands.
    """
    index = chunk_indices(data, frames, chunk)  # [N, H]
    targets = data.action[index]  # [N, H, A]
    if relative:
        targets = targets - data.state[frames][:, None, :]
    aux = data.aux[frames] if data.aux is not None else np.zeros((len(frames), 0), np.float32)
    return {
        "state_mean": torch.from_numpy(data.state[frames].mean(0)),
        "state_std": torch.from_numpy(_state_std(data.state[frames])),
        "flow_mean": torch.from_numpy(targets.mean(0)),
        "flow_std": torch.from_numpy(targets.std(0) + 1e-4),
        "aux_mean": torch.from_numpy(aux.mean(0)),
        "aux_std": torch.from_numpy(aux.std(0) + 1e-4),
    }


def _state_std(state: np.ndarray) -> np.ndarray:
    """Per-column std ``[S]`` of ``state [N, S]`` (+1e-4); 1 for constant columns."""
    std = state.std(0)
    return np.where(std < CONSTANT_STD, np.float32(1.0), std + np.float32(1e-4)).astype(np.float32)


def chunk_indices(data: PolicyData, frames: np.ndarray, chunk: int) -> np.ndarray:
    """Rows of ``a[t .. t + H - 1]`` for each frame ``t`` ``[N] -> [N, H]`` (clamped to the end)."""
    position = data.frame_episode()[frames]
    last = data.episode_start[position] + data.episode_length[position] - 1
    return np.minimum(frames[:, None] + np.arange(chunk)[None, :], last[:, None])


def shift_images(images: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Translate uint8 ``[B, H, W, 3]`` by ``shifts [B, 2]`` (dy, dx) pixels, edges replicated."""
    b, h, w, _ = images.shape
    rows = np.clip(np.arange(h)[None, :] - shifts[:, :1], 0, h - 1)  # [B, H]
    cols = np.clip(np.arange(w)[None, :] - shifts[:, 1:], 0, w - 1)  # [B, W]
    return images[np.arange(b)[:, None, None], rows[:, :, None], cols[:, None, :]]


def make_batch(
    data: PolicyData,
    frames: np.ndarray,
    chunk: int,
    shift: int,
    rng: np.random.Generator,
    size: int,
) -> Batch:
    """``size`` random frames of ``frames``: images, state, chunk, noise, tau, aux (CPU tensors)."""
    t = rng.choice(frames, size=size)
    images = {}
    for camera in data.cameras:
        batch = data.frames[camera][t]
        if shift:
            batch = shift_images(batch, rng.integers(-shift, shift + 1, size=(size, 2)))
        images[camera] = torch.from_numpy(np.ascontiguousarray(batch))
    action_dim = data.action.shape[1]
    out: Batch = {
        "images": images,
        "state": torch.from_numpy(data.state[t]),
        "chunk": torch.from_numpy(data.action[chunk_indices(data, t, chunk)]),
        "noise": torch.from_numpy(rng.standard_normal((size, chunk, action_dim)).astype("f4")),
        "tau": torch.from_numpy(rng.uniform(0.0, 1.0, size=size).astype(np.float32)),
    }
    if data.aux is not None:
        out["aux"] = torch.from_numpy(data.aux[t])
    return out


def flow_loss_terms(
    net: DemoPolicyNet, forward: nn.Module, batch: Batch, aux_weight: float
) -> dict[str, torch.Tensor]:
    """``{"loss", "flow"[, "aux"]}`` of one batch; the model is called through ``forward``."""
    with torch.no_grad():
        target_rel = net.to_flow(batch["chunk"]) - net.state_offset(batch["state"])
    tau = batch["tau"]
    noise = batch["noise"]
    x_rel = tau[:, None, None] * noise + (1.0 - tau[:, None, None]) * target_rel
    v, aux = forward(batch["images"], batch["state"], x_rel, tau)
    terms = {"flow": ((v - (noise - target_rel)) ** 2).mean()}
    total = terms["flow"]
    if aux is not None and "aux" in batch:
        aux_target = (batch["aux"] - net.aux_mean) / net.aux_std
        terms["aux"] = ((aux - aux_target) ** 2).mean()
        if aux_weight > 0:
            total = total + aux_weight * terms["aux"]
        else:
            terms["aux"] = terms["aux"].detach()
    terms["loss"] = total
    return terms


class PolicyTask:
    """Trains a :class:`DemoPolicyNet`; exports the frozen-policy checkpoint folder."""

    def __init__(
        self,
        net: DemoPolicyNet,
        data: PolicyData,
        train_frames: np.ndarray,
        eval_frames: np.ndarray,
        *,
        batch_size: int,
        seed: int,
        rank: int = 0,
        shift: int = 0,
        aux_weight: float = 1.0,
        eval_config: HeldOutConfig | None = None,
        device: torch.device | None = None,
    ) -> None:
        self.model: nn.Module = net
        self.net = net
        self.data = data
        self.train_frames, self.eval_frames = train_frames, eval_frames
        self.batch_size, self.seed, self.rank = batch_size, seed, rank
        self.shift, self.aux_weight = shift, aux_weight
        self.eval_config = eval_config or policy_held_out()
        self.device = device or torch.device("cpu")

    def batch(self, step: int) -> Batch:
        """Training batch ``step`` (pure function of ``(seed, rank, step)``)."""
        rng = np.random.default_rng([self.seed, self.rank, step])
        chunk = self.net.config.chunk_size
        return make_batch(self.data, self.train_frames, chunk, self.shift, rng, self.batch_size)

    def batches(self, start_step: int) -> Iterator[Batch]:
        """Batches ``start_step, start_step + 1, ...``."""
        step = start_step
        while True:
            yield self.batch(step)
            step += 1

    def loss(self, forward: nn.Module, batch: Batch, step: int) -> dict[str, torch.Tensor]:
        """Flow-matching loss (+ auxiliary term) of one batch."""
        del step
        return flow_loss_terms(self.net, forward, batch, self.aux_weight)

    @torch.no_grad()
    def evaluate(self, step: int) -> list[dict[str, Any]]:
        """Held-out flow loss, sampled-chunk error (raw units), aux error (m) on fixed batches."""
        del step
        if len(self.eval_frames) == 0:
            return []
        cfg = self.eval_config
        sums: dict[str, float] = {}
        for n in range(cfg.batches):
            rng = np.random.default_rng([cfg.seed, n])
            chunk = self.net.config.chunk_size
            batch = make_batch(self.data, self.eval_frames, chunk, 0, rng, cfg.batch_size)
            batch = to_device(batch, self.device)
            terms = flow_loss_terms(self.net, self.net, batch, self.aux_weight)
            latents = {c: self.net.encoder(batch["images"][c], c) for c in self.net.cameras}
            steps = self.net.config.num_steps
            sampled = euler_sample(self.net, latents, batch["state"], batch["noise"], steps)
            terms["chunk_mae"] = (sampled - batch["chunk"]).abs().mean()
            terms["first_action_mae"] = (sampled[:, 0] - batch["chunk"][:, 0]).abs().mean()
            if self.net.head.aux is not None and "aux" in batch:
                ctx = self.net.context(latents, batch["state"])
                found = self.net.head.aux(ctx) * self.net.aux_std + self.net.aux_mean
                terms["aux_mse_m2"] = ((found - batch["aux"]) ** 2).mean()
            for key, value in terms.items():
                sums[key] = sums.get(key, 0.0) + float(value) / cfg.batches
        if "aux_mse_m2" in sums:
            sums["aux_rmse_m"] = sums.pop("aux_mse_m2") ** 0.5
        return [{"split": "eval", "n": cfg.batches * cfg.batch_size, **sums}]

    def export(self, folder: Path) -> None:
        """Write the demo policy checkpoint folder (config, weights, stats)."""
        save_demo_policy(self.net, folder)

    def state_dict(self) -> dict[str, Any]:
        """Nothing beyond the step: batches are a pure function of it."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Nothing to restore."""
        del state

    def close(self) -> None:
        """Nothing to release (the data lives in memory)."""


def build_policy_net(
    data: PolicyData, model: PolicyModelConfig, stats: dict[str, torch.Tensor]
) -> DemoPolicyNet:
    """A fresh :class:`DemoPolicyNet` shaped for ``data``."""
    encoder = DemoEncoderConfig(
        cameras=list(data.cameras), image_size=list(model.image_size), grid=list(model.grid),
        dim=model.dim, widths=list(model.widths),
    )  # fmt: skip
    config = DemoPolicyConfig(
        state_dim=int(data.state.shape[1]), action_dim=int(data.action.shape[1]),
        chunk_size=model.chunk_size, relative=model.relative, keypoints=model.keypoints,
        pooled=model.pooled, context=model.context, hidden=model.hidden, depth=model.depth,
        aux_dim=0 if data.aux is None else int(data.aux.shape[1]), num_steps=model.num_steps,
        frame_size=[int(n) for n in data.frames[data.cameras[0]].shape[1:3]],
        robot_type=data.robot_type or None, fps=float(data.fps),
    )  # fmt: skip
    return DemoPolicyNet(encoder, config, stats)


@register_task("policy", PolicyTaskOptions)
def build_policy_task(options: PolicyTaskOptions, context: TaskContext) -> PolicyTask:
    """Load the dataset into memory, split it, compute statistics, build the net."""
    cfg = options.data
    relative = options.model.relative
    data = load_policy_data(
        cfg.dataset, cfg.cameras, cfg.aux, cfg.max_episodes, relative, cfg.state_key,
        cfg.action_key,
    )  # fmt: skip
    episodes = range(len(data.episode_start))  # positions in the dataset
    train_eps, eval_eps = split_episodes(episodes, cfg.eval_episodes, f"the dataset {cfg.dataset}")
    train_frames, eval_frames = data.frames_of(train_eps), data.frames_of(eval_eps)
    chunk = options.model.chunk_size
    stats = compute_stats(data, train_frames, chunk, options.model.relative)
    net = build_policy_net(data, options.model, stats)
    return PolicyTask(
        net, data, train_frames, eval_frames, batch_size=context.batch_size,
        seed=context.seed, rank=context.rank, shift=cfg.shift, aux_weight=options.loss.aux,
        eval_config=options.eval, device=context.device,
    )  # fmt: skip
