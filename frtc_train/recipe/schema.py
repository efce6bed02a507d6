"""The typed recipe: sections shared by every kind (run, train, optim).

The kind's own sections (``data``, ``adapter``, ``loss``, ``policy``, ``eval`` for kind
``adapter``) sit at the top level of the YAML too; their schema is the options dataclass that
the kind registered (:mod:`frtc_train.trainer.task`) and lands in :attr:`Recipe.task`.
Defaults are the paper's (Adam, lr 3e-4 cosine to 1e-6 with warmup, batch 128, 200k steps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from frtc_data.errors import did_you_mean
from frtc_train.recipe.typed import RecipeError, expand_home

RESUME_MODES = ("auto", "never")


def _at_least(owner: str, name: str, value: float, low: float) -> None:
    if value < low:
        raise RecipeError(f"{owner}.{name} must be >= {low:g}, got {value:g}")


@dataclass
class TrainConfig:
    """How long and how often: steps, batch, clipping, logging, checkpoints, evaluation."""

    steps: int = 200_000  # optimisation steps in total (the paper: 200k); the schedule spans them
    batch_size: int = 128  # global batch, split evenly across torchrun ranks (the paper: 128)
    grad_clip: float = 1.0  # max global gradient norm; 0 disables clipping
    log_every: int = 50  # steps between JSONL / TensorBoard rows
    checkpoint_every: int = 5000  # steps between checkpoints (one is always written at the end)
    keep_checkpoints: int = 3  # newest checkpoints kept on disk; 0 keeps every one
    eval_every: int = 5000  # steps between held-out evaluations (and at the end); 0 disables
    num_workers: int = 2  # data-loading worker processes per rank; 0 loads in the training loop
    stop_at: int | None = None  # end this run after this step (resume continues); None: steps
    progress: bool = True  # tqdm progress bar on rank 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every", "checkpoint_every"):
            _at_least("train", name, getattr(self, name), 1)
        for name in ("grad_clip", "keep_checkpoints", "eval_every", "num_workers"):
            _at_least("train", name, getattr(self, name), 0)
        if self.stop_at is not None:
            _at_least("train", "stop_at", self.stop_at, 1)


@dataclass
class OptimConfig:
    """Optimiser and learning-rate schedule (linear warmup, then cosine to ``final_lr``)."""

    name: Literal["adam", "adamw"] = "adam"  # torch.optim.Adam or AdamW
    lr: float = 3e-4  # peak learning rate (the paper: 3e-4)
    final_lr: float = 1e-6  # learning rate at the last step (the paper: 1e-6)
    warmup_steps: int = 1000  # linear warmup from 0 over this many steps
    schedule: Literal["cosine", "constant"] = "cosine"  # decay after warmup
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])  # Adam betas
    eps: float = 1e-8  # Adam epsilon
    weight_decay: float = 0.0  # L2 (adam) or decoupled (adamw) weight decay

    def __post_init__(self) -> None:
        _at_least("optim", "lr", self.lr, 0)
        _at_least("optim", "final_lr", self.final_lr, 0)
        _at_least("optim", "warmup_steps", self.warmup_steps, 0)
        _at_least("optim", "weight_decay", self.weight_decay, 0)
        if self.eps <= 0:
            raise RecipeError(f"optim.eps must be > 0, got {self.eps:g}")
        if self.schedule == "cosine" and self.final_lr > self.lr:
            raise RecipeError(
                f"optim.final_lr ({self.final_lr:g}) is above optim.lr ({self.lr:g}): the cosine "
                "schedule would raise the learning rate; lower optim.final_lr"
            )
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise RecipeError(f"optim.betas must be two numbers in [0, 1), got {self.betas}")


@dataclass
class HeldOutConfig:
    """A task's held-out evaluation (its ``eval:`` section): the same batches every time."""

    batches: int = 8  # batches drawn from the held-out episodes per evaluation
    batch_size: int = 64  # tuples (adapter) or frames (policy) per batch
    seed: int = 1234  # seed of the held-out batches

    def __post_init__(self) -> None:
        if self.batches < 1 or self.batch_size < 1:
            raise RecipeError("eval.batches and eval.batch_size must be >= 1")


@dataclass
class Recipe:
    """A resolved recipe: shared sections plus the kind's options in :attr:`task`."""

    kind: str  # which task trains: adapter | policy
    output_dir: str  # run folder: recipe.yaml, logs, checkpoints/, the exported model/
    seed: int = 0  # seeds data order, initialisation and loss noise
    resume: str = "auto"  # auto: continue from the newest checkpoint; never; or a checkpoint dir
    device: str = "auto"  # auto (cuda when available, else cpu), cpu, cuda, cuda:1, ...
    precision: Literal["auto", "fp32", "bf16"] = "auto"  # auto: bf16 autocast on CUDA, else fp32
    train: TrainConfig = field(default_factory=TrainConfig)  # steps, batch, logging, checkpoints
    optim: OptimConfig = field(default_factory=OptimConfig)  # optimiser and schedule
    task: Any = None  # the kind's options (filled by the loader; not a YAML key)

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise RecipeError(f"seed must be >= 0, got {self.seed}")
        if not self.output_dir:
            raise RecipeError("output_dir is empty; name the run folder")
        self.output_dir = expand_home(self.output_dir)
        self.resume = resume_setting(self.resume)


def resume_setting(value: str) -> str:
    """``auto``, ``never`` or a checkpoint folder (``~`` expanded); a near miss of a mode is
    refused rather than read as a folder."""
    if value in RESUME_MODES:
        return value
    hint = did_you_mean(value, RESUME_MODES)
    if not value or (hint and "/" not in value and not Path(value).exists()):
        raise RecipeError(
            f"resume must be auto, never or a checkpoints/step_* folder, got {value!r}{hint}"
        )
    return expand_home(value)


COMMON_KEYS = ("kind", "output_dir", "seed", "resume", "device", "precision", "train", "optim")
