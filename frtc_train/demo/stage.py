"""One stage of a reusable pipeline: what it runs, what it reads and what it leaves behind."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Stage:
    """A pipeline stage.

    ``run`` executes it and returns an exit status (0: success). ``config`` is everything that
    determines its result besides its upstream stages (JSON-able; it is fingerprinted).
    """

    name: str  # short id, also the marker's file name ("record", "convert", ...)
    title: str  # what the progress display calls it
    run: Callable[[], int]  # executes the stage; 0 on success
    command: str  # the equivalent command line, shown to the user
    config: dict[str, Any]  # settings that determine the result (fingerprinted)
    outputs: tuple[Path, ...]  # files that exist once the stage finished
    clean: tuple[Path, ...] = ()  # paths removed before a fresh (non-resumed) run
    upstream: tuple[str, ...] = ()  # names of the stages whose outputs it reads
    resumable: bool = False  # an interrupted run continues in place (trainers, cache)
    requires: tuple[str, ...] = field(default=())  # modules that must exist to run it
