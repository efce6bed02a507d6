"""What a run folder or one of its checkpoints holds (``frtc-train info RUN``): the step it
reached of how many, its checkpoints, whether a run trains in it now, its last held-out row and
the newest exported model. Everything is read from the files; nothing is written."""

from __future__ import annotations

import contextlib
import fcntl
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safetensors import SafetensorError, safe_open

from frtc_data.errors import FrtcUserError
from frtc_train.recipe.loader import RESOLVED_FILE, read_yaml
from frtc_train.trainer import checkpoint
from frtc_train.trainer.logs import EVAL_LOG
from frtc_train.trainer.loop import CHECKPOINT_DIR, EXPORT_DIR, LOCK_FILE


@dataclass
class RunStatus:
    """A run folder (or one checkpoint of it) as its files describe it."""

    folder: Path  # the run folder
    kind: str  # recipe kind ("adapter", "policy"; "" when neither recipe nor checkpoint says)
    total: int | None  # train.steps of the newest checkpoint (or of the recipe)
    checkpoint: Path | None  # the checkpoint described: the newest complete one, or the one named
    step: int | None  # its step (None: no checkpoint yet)
    world_size: int | None  # processes that wrote it
    checkpoints: list[Path] = field(default_factory=list)  # the run's complete checkpoints
    holder: str | None = None  # "pid N on HOST" while a run trains in the folder
    evaluation: dict[str, Any] | None = None  # the last overall held-out row (delay "all")
    model: Path | None = None  # the exported model of that checkpoint (or the run's model/)
    damaged: str | None = None  # why the run's newest checkpoint, newer than this one, is unusable

    @property
    def finished(self) -> bool:
        """Whether the run reached its ``train.steps``."""
        return self.step is not None and self.total is not None and self.step >= self.total


def run_status(folder: Path) -> RunStatus:
    """The status of run folder ``folder`` (at its newest complete checkpoint)."""
    root = folder / CHECKPOINT_DIR
    latest = checkpoint.latest_checkpoint(root)
    if latest is not None:
        status = _newest_usable_status(latest, folder)
    else:
        recipe = _resolved_recipe(folder)
        train = recipe.get("train")
        steps = train.get("steps") if isinstance(train, dict) else None
        status = RunStatus(folder=folder, kind=str(recipe.get("kind", "")),
                           total=steps if isinstance(steps, int) else None,
                           checkpoint=None, step=None, world_size=None)  # fmt: skip
        status.model = folder / EXPORT_DIR if (folder / EXPORT_DIR).is_dir() else None
    status.holder = lock_holder(folder)
    return status


def _newest_usable_status(latest: Path, run: Path) -> RunStatus:
    """The status at ``latest`` or, when it is damaged (a run killed by a full disk), at the
    newest older checkpoint that reads, with the damage noted; none reads: the damage error."""
    try:
        return checkpoint_status(latest, run)
    except checkpoint.DamagedCheckpointError as err:
        damage = err
    older = [p for p in checkpoint.list_checkpoints(latest.parent) if p.name < latest.name]
    for candidate in reversed(older):
        with contextlib.suppress(checkpoint.DamagedCheckpointError):
            status = checkpoint_status(candidate, run)
            status.damaged = str(damage)
            return status
    raise damage


def checkpoint_status(folder: Path, run: Path | None = None) -> RunStatus:
    """The status at checkpoint ``folder`` (a ``checkpoints/step_*`` folder) of run ``run``
    (default: the folder two levels up); a damaged checkpoint is a one-line error."""
    state = checkpoint.read_state(folder)
    check_readable(folder)
    run = folder.parent.parent if run is None else run
    recipe = state.get("recipe")
    recipe = recipe if isinstance(recipe, dict) else {}
    total = state.get("total_steps")
    model = folder / EXPORT_DIR
    return RunStatus(
        folder=run, kind=str(recipe.get("kind", "")),
        total=total if isinstance(total, int) else None, checkpoint=folder,
        step=int(state["step"]), world_size=int(state["world_size"]),
        checkpoints=checkpoint.list_checkpoints(run / CHECKPOINT_DIR),
        evaluation=last_evaluation(run, int(state["step"])),
        model=model if model.is_dir() else None,
    )  # fmt: skip


def check_readable(folder: Path) -> None:
    """Refuse a checkpoint whose tensor files are missing or damaged (e.g. truncated by a full
    disk): their headers and sizes are read, not their tensors."""
    ranks = sorted(folder.glob("rng_rank*.safetensors"))
    for path in [folder / checkpoint.WEIGHTS_FILE, folder / checkpoint.OPTIMIZER_FILE, *ranks]:
        try:
            with safe_open(str(path), framework="pt"):
                pass
        except (SafetensorError, OSError) as err:
            raise checkpoint.DamagedCheckpointError(
                f"checkpoint {folder} is damaged: {path.name} cannot be read ({err}); "
                f"{checkpoint.older_checkpoint_hint(folder)}"
            ) from err


def last_evaluation(run: Path, step: int) -> dict[str, Any] | None:
    """The overall held-out row (``delay: "all"``, else the last row) of the newest evaluation
    at or before ``step`` in ``run``'s ``eval.jsonl``."""
    path = run / EVAL_LOG
    if not path.is_file():
        return None
    rows = []
    for line in path.read_text(errors="replace").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            row = json.loads(line)
            if isinstance(row, dict) and isinstance(row.get("step"), int) and row["step"] <= step:
                rows.append(row)
    if not rows:
        return None
    newest = [r for r in rows if r["step"] == rows[-1]["step"]]
    return next((r for r in newest if r.get("delay") == "all"), newest[-1])


def lock_holder(folder: Path) -> str | None:
    """``pid N on HOST`` when a frtc-train run holds ``folder``'s lock now, else None."""
    path = folder / LOCK_FILE
    try:
        handle = path.open()
    except OSError:
        return None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return handle.read().strip() or "unknown process"
        except OSError:
            return None
        return None  # a lock file a killed run left: nobody holds it


def _resolved_recipe(folder: Path) -> dict[str, Any]:
    """The run's ``recipe.yaml`` as a mapping ({} when there is none or it is unreadable)."""
    path = folder / RESOLVED_FILE
    if not path.is_file():
        return {}
    try:
        return read_yaml(path)
    except FrtcUserError:
        return {}
