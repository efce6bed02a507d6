"""What a recipe kind plugs into the trainer: an options schema and a task builder.

A kind registers ``register_task(kind, Options)(builder)``; ``builder(options, context)``
returns a :class:`Task`. The trainer owns the loop, optimiser, schedule, checkpoints, logs and
DDP; the task owns the model, the data stream, the loss, evaluation and the export format.
The kinds themselves (name -> options, builder) are listed in :mod:`frtc_train.recipe.kinds`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from frtc_train.recipe.kinds import TaskKind, get_task_kind, register_kind

Batch = dict[str, Any]  # tensors, or dicts of tensors (per camera)


@dataclass
class TaskContext:
    """Plain facts about the run that a task builder needs."""

    device: torch.device  # where the model and batches live
    rank: int  # torchrun rank (0 when single process)
    world_size: int  # number of ranks
    seed: int  # recipe seed
    batch_size: int  # per-rank batch (global batch // world_size)
    num_workers: int  # data-loading workers per rank
    output_dir: Path  # the run folder


class Task(Protocol):
    """One kind of training: model, data, loss, evaluation, export."""

    model: nn.Module  # the trainable module (the trainer wraps it in DDP)

    def batches(self, start_step: int) -> Iterator[Batch]:
        """This rank's batches for steps ``start_step, start_step + 1, ...`` (CPU tensors).

        Batch ``n`` must be a pure function of ``(seed, rank, n)`` so that resume is exact.
        """
        ...

    def loss(self, forward: nn.Module, batch: Batch, step: int) -> dict[str, torch.Tensor]:
        """``{"loss": scalar, <term>: scalar, ...}``; call the model through ``forward``."""
        ...

    def evaluate(self, step: int) -> list[dict[str, Any]]:
        """Held-out metrics as JSONL rows (rank 0 only; may return ``[]``)."""
        ...

    def export(self, folder: Path) -> None:
        """Write the user-loadable model folder (e.g. ``FutureRTCAdapter.save_pretrained``)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """JSON-able task state saved with each checkpoint (e.g. the sampler's)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` on resume."""
        ...

    def close(self) -> None:
        """Release workers and files."""
        ...


def to_device(batch: Any, device: torch.device) -> Any:
    """Move a batch (tensors, dicts of tensors) to ``device``."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    return batch


TaskBuilder = Callable[[Any, TaskContext], Task]


def register_task(name: str, options: type) -> Callable[[TaskBuilder], TaskBuilder]:
    """Decorator registering ``builder(options, context) -> Task`` for recipe kind ``name``."""

    def wrap(builder: TaskBuilder) -> TaskBuilder:
        register_kind(TaskKind(name, options, builder))
        return builder

    return wrap


def build_task(kind: str, options: Any, context: TaskContext) -> Task:
    """The :class:`Task` of recipe kind ``kind`` for its ``options`` (a recipe's ``task``)."""
    task: Task = get_task_kind(kind).builder(options, context)
    return task
