"""Optimiser and learning-rate schedule (pure function of the step: nothing to pickle)."""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch

from frtc_train.recipe.schema import OptimConfig


def build_optimizer(
    params: Iterable[torch.nn.Parameter], config: OptimConfig
) -> torch.optim.Optimizer:
    """Adam or AdamW over ``params`` with the recipe's betas, eps and weight decay.

    The fused kernel where every parameter allows it (float, on the CPU or CUDA): one pass over
    all parameters per step instead of a dozen elementwise ops (about 10 % of a demo policy step
    on the CPU).
    """
    cls = torch.optim.AdamW if config.name == "adamw" else torch.optim.Adam
    trainable = [p for p in params if p.requires_grad]
    fused = bool(trainable) and all(
        p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in trainable
    )
    b1, b2 = config.betas
    return cls(
        trainable,
        lr=config.lr,
        betas=(b1, b2),
        eps=config.eps,
        weight_decay=config.weight_decay,
        fused=fused or None,
    )


def lr_at(step: int, total: int, config: OptimConfig) -> float:
    """Learning rate of optimisation step ``step`` (0-based) of ``total``.

    Linear warmup ``lr * (step + 1) / warmup``, then cosine from ``lr`` to ``final_lr`` at the
    last step (or constant ``lr``).
    """
    warmup = min(config.warmup_steps, max(total - 1, 0))
    if step < warmup:
        return config.lr * (step + 1) / warmup
    if config.schedule == "constant":
        return config.lr
    span = max(total - 1 - warmup, 1)
    progress = min(max(step - warmup, 0) / span, 1.0)
    return config.final_lr + 0.5 * (config.lr - config.final_lr) * (
        1 + math.cos(math.pi * progress)
    )


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set every parameter group's learning rate."""
    for group in optimizer.param_groups:
        group["lr"] = lr
