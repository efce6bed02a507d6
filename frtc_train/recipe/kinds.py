"""Recipe kinds: the name a recipe's ``kind:`` gives -> its options schema and its task builder.

A kind's module calls :func:`frtc_train.trainer.task.register_task` (which lands here); the
recipe loader reads :attr:`TaskKind.options` to validate the kind's sections, the trainer calls
:attr:`TaskKind.builder`. Kinds are imported lazily from :data:`TASK_MODULES`, so loading a
recipe imports only its own kind (and the recipe package never imports the trainer).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from frtc_data.registry import LazyRegistry

TASK_MODULES = {
    "adapter": "frtc_train.adapter.task",
    "policy": "frtc_train.policies.demo_policy.task",
}


@dataclass
class TaskKind:
    """A registered recipe kind."""

    name: str
    options: type  # dataclass of the kind's top-level recipe sections
    builder: Callable[[Any, Any], Any]  # (options, trainer.task.TaskContext) -> trainer Task


_KINDS: LazyRegistry[TaskKind] = LazyRegistry("recipe kind", TASK_MODULES)


def register_kind(kind: TaskKind) -> None:
    """Register ``kind`` under its name (called by ``trainer.task.register_task``)."""
    _KINDS.register(kind.name)(kind)


def task_kinds() -> list[str]:
    """All recipe kinds."""
    return _KINDS.names()


def get_task_kind(name: str) -> TaskKind:
    """The registered kind ``name`` (importing its module on first use)."""
    return _KINDS.get(name)
