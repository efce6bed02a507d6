"""Atomic, pickle-free checkpoints and exact resume.

A checkpoint is a folder ``checkpoints/step_XXXXXXXX/`` (written as ``.tmp-step_...`` and renamed
when complete; ``checkpoints/latest`` names the newest)::

    trainer_state.json        step, world size, optimiser param groups, task (sampler) state
    weights.safetensors       the trainable module's state_dict (what resume loads)
    optimizer.safetensors     optimiser tensors, keys "state.<param index>.<name>"
    rng_rank<r>.safetensors   torch (and CUDA) RNG state of every rank, and its loss sums since
                              the last log row ("window.*": the next row averages the same steps)
    model/                    the task's export (for kind adapter: a from_pretrained folder)
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from frtc_data.errors import FrtcUserError
from frtc_train.trainer import distributed
from frtc_train.trainer.distributed import DistInfo
from frtc_train.trainer.task import Task

FORMAT = "frtc-trainer-checkpoint"
VERSION = 1
STATE_FILE = "trainer_state.json"
WEIGHTS_FILE = "weights.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"
EXPORT_DIR = "model"
LATEST_FILE = "latest"
WINDOW_PREFIX = "window."  # this rank's log-window sums in its rng file


def _rng_file(rank: int) -> str:
    return f"rng_rank{rank}.safetensors"


def optimizer_to_files(
    optimizer: torch.optim.Optimizer,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split an optimiser state dict into safetensors tensors and a JSON-able rest."""
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in state["state"].items():
        for name, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{index}.{name}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(index), {})[name] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def optimizer_from_files(
    optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], rest: dict[str, Any]
) -> None:
    """Inverse of :func:`optimizer_to_files`: the saved moments and step counters, under the
    hyperparameters ``optimizer`` was built with (the recipe's ``optim.betas``, ``eps``,
    ``weight_decay``; the saved ones would silently undo a change that the resume notes)."""
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        _, index, name = key.split(".", 2)
        state.setdefault(int(index), {})[name] = value
    for index, entry in rest["scalars"].items():
        state.setdefault(int(index), {}).update(entry)
    live = optimizer.state_dict()["param_groups"]
    groups = [
        {**{k: tuple(v) if k == "betas" else v for k, v in saved.items()},
         **{k: v for k, v in now.items() if k != "params"}}
        for saved, now in zip(rest["param_groups"], live, strict=False)
    ]  # fmt: skip
    optimizer.load_state_dict({"state": state, "param_groups": groups})


def _rng_tensors(device: torch.device) -> dict[str, torch.Tensor]:
    out = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        out["cuda"] = torch.cuda.get_rng_state(device)
    return out


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def save_checkpoint(
    root: Path,
    step: int,
    *,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    task: Task,
    info: DistInfo,
    device: torch.device,
    extra: dict[str, Any],
    window: dict[str, torch.Tensor] | None = None,
) -> Path:
    """Write ``root/step_<step>`` atomically (every rank calls it; rank 0 writes the files).

    ``window``: this rank's loss sums since the last log row (CPU tensors), kept beside its RNG.
    """
    name = f"step_{step:08d}"
    final, tmp = root / name, root / f".tmp-{name}"
    try:
        if info.is_main:
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
        distributed.barrier(info)
        own = {f"{WINDOW_PREFIX}{k}": v for k, v in (window or {}).items()}
        save_file({**_rng_tensors(device), **own}, str(tmp / _rng_file(info.rank)))
        distributed.barrier(info)
        if info.is_main:
            weights = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
            save_file(weights, str(tmp / WEIGHTS_FILE))
            opt_tensors, opt_rest = optimizer_to_files(optimizer)
            save_file(opt_tensors, str(tmp / OPTIMIZER_FILE))
            task.export(tmp / EXPORT_DIR)
            state = {"format": FORMAT, "version": VERSION, "step": step,
                     "world_size": info.world_size, "optimizer": opt_rest,
                     "task": task.state_dict(), **extra}  # fmt: skip
            _write_json(tmp / STATE_FILE, state)
            _publish(root, tmp, final)
    except BaseException:  # a full disk, Ctrl-C: no half-written folder is left to take space
        if info.is_main:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    distributed.barrier(info)
    return final


def _publish(root: Path, tmp: Path, final: Path) -> None:
    """Rename the finished temp folder into place and point ``latest`` at it."""
    if final.exists():  # the same step written again (e.g. the end of a resumed run)
        old = root / f".old-{final.name}"
        shutil.rmtree(old, ignore_errors=True)
        final.replace(old)
        tmp.replace(final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.replace(final)
    pointer = root / (LATEST_FILE + ".tmp")
    pointer.write_text(final.name + "\n")
    pointer.replace(root / LATEST_FILE)


def list_checkpoints(root: Path) -> list[Path]:
    """Complete checkpoints under ``root``, oldest first."""
    if not root.is_dir():
        return []
    found = [p for p in root.glob("step_*") if (p / STATE_FILE).is_file()]
    return sorted(found, key=lambda p: p.name)


def latest_checkpoint(root: Path) -> Path | None:
    """The newest complete checkpoint (``latest`` if valid, else the highest step)."""
    try:  # only a hint: an unreadable or overwritten pointer falls back to the highest step
        name = (root / LATEST_FILE).read_bytes().decode("utf-8").strip()
    except (OSError, UnicodeDecodeError):
        name = ""
    if name.startswith("step_") and "/" not in name and (root / name / STATE_FILE).is_file():
        return root / name
    found = list_checkpoints(root)
    return found[-1] if found else None


def prune(root: Path, keep: int) -> None:
    """Delete all but the ``keep`` newest checkpoints (``keep == 0`` keeps all)."""
    if keep <= 0:
        return
    for old in list_checkpoints(root)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def step_of(folder: Path) -> int:
    """The step of checkpoint folder ``step_XXXXXXXX``."""
    return int(folder.name.removeprefix("step_"))


def move_later(root: Path, step: int, dest: Path) -> list[str]:
    """Move the checkpoints of ``root`` after ``step`` into ``dest`` (a branch that a run
    resumed from ``step`` leaves); return their names, oldest first.

    ``latest`` is pointed at the newest checkpoint left (or removed when none is left).
    """
    found = [p for p in list_checkpoints(root) if p.name.removeprefix("step_").isdigit()]
    later = [p for p in found if step_of(p) > step]
    if not later:
        return []
    dest.mkdir(parents=True, exist_ok=True)
    for folder in later:
        folder.replace(dest / folder.name)
    left = list_checkpoints(root)
    pointer = root / LATEST_FILE
    if left:
        tmp = root / (LATEST_FILE + ".tmp")
        tmp.write_text(left[-1].name + "\n")
        tmp.replace(pointer)
    else:
        pointer.unlink(missing_ok=True)
    return [p.name for p in later]


class DamagedCheckpointError(FrtcUserError):
    """A checkpoint whose files are truncated, corrupt or unreadable (an older one may be fine);
    its message names the older checkpoint to resume from."""


def read_state(folder: Path) -> dict[str, Any]:
    """``trainer_state.json`` of a checkpoint, checked: a damaged or unreadable one (truncated,
    overwritten, its fields missing) is a one-line error naming an older checkpoint to use."""
    path = folder / STATE_FILE
    if not path.is_file():
        raise FrtcUserError(
            f"{folder} is not a frtc-train checkpoint (no {STATE_FILE}); pass a "
            "checkpoints/step_* folder or resume=auto"
        )
    try:
        state = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise DamagedCheckpointError(
            f"{path} cannot be read ({err.strerror}); make it readable, or "
            f"{older_checkpoint_hint(folder)}"
        ) from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _corrupt(path, str(err)) from err
    if not isinstance(state, dict):
        raise _corrupt(path, f"it holds a {type(state).__name__}, not a mapping")
    if state.get("format") != FORMAT:
        raise FrtcUserError(f"{path} is not a {FORMAT} state; pass a checkpoints/step_* folder")
    version = state.get("version")
    if isinstance(version, int) and not isinstance(version, bool) and version > VERSION:
        raise FrtcUserError(
            f"{path} is {FORMAT} version {version}, written by a newer frtc (this one reads "
            f"version {VERSION}); upgrade frtc to resume it, or train afresh into another "
            "output_dir"
        )
    if version != VERSION:
        raise FrtcUserError(f"{path} is not a version-{VERSION} {FORMAT}")
    problem = _state_problem(state)
    if problem:
        raise _corrupt(path, problem)
    return state


STATE_FIELDS: dict[str, type] = {"step": int, "world_size": int, "optimizer": dict, "task": dict}


def _state_problem(state: dict[str, Any]) -> str | None:
    """What is missing or mistyped in a checkpoint state (None when its fields are usable)."""
    for name, kind in STATE_FIELDS.items():
        value = state.get(name)
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"its '{name}' is {value!r}, not {'an integer' if kind is int else 'a mapping'}"
    if state["step"] < 0 or state["world_size"] < 1:
        return f"step {state['step']} / world_size {state['world_size']} are out of range"
    optimizer = state["optimizer"]
    if not isinstance(optimizer.get("param_groups"), list) or not isinstance(
        optimizer.get("scalars"), dict
    ):
        return "its optimizer state lacks param_groups or scalars"
    return None


def _corrupt(path: Path, why: str) -> DamagedCheckpointError:
    """The error for a damaged ``trainer_state.json`` at ``path``."""
    return DamagedCheckpointError(
        f"{path} is corrupt ({why}); {older_checkpoint_hint(path.parent)}"
    )


def older_checkpoint_hint(folder: Path) -> str:
    """What to do about damaged checkpoint ``folder``: resume from the newest complete one
    before it (named as ``resume=`` takes it), or train afresh."""
    older = [p for p in list_checkpoints(folder.parent) if p.name < folder.name]
    if not older:
        return "no older checkpoint is left: train afresh into another output_dir"
    return f"resume from an older one (resume={folder.parent.name}/{older[-1].name})"


def check_resumable(folder: Path, info: DistInfo, steps: int) -> dict[str, Any]:
    """The state of checkpoint ``folder`` if this run (``info``, ``steps``) can continue it."""
    state = read_state(folder)
    _check_world_size(folder, state, info)
    if int(state["step"]) > steps:
        raise FrtcUserError(
            f"checkpoint {folder} is at step {state['step']}, past train.steps={steps}; set "
            f"train.steps to at least {state['step']} to continue that run, or train into "
            "another output_dir"
        )
    return state


def check_kind(folder: Path, kind: str) -> None:
    """Refuse to continue checkpoint ``folder`` with a recipe of another ``kind`` (its weights
    and sampler belong to a model of its own kind: torch would only list missing keys)."""
    saved = read_state(folder).get("recipe")
    was = saved.get("kind") if isinstance(saved, dict) else None
    if isinstance(was, str) and was != kind:
        raise FrtcUserError(
            f"checkpoint {folder} is of a kind {was} run but this recipe is kind {kind}; a run "
            f"cannot change kind: train into another output_dir"
        )


def _check_world_size(folder: Path, state: dict[str, Any], info: DistInfo) -> None:
    """Resume needs the number of processes that wrote the checkpoint (its sampler shards)."""
    saved = state["world_size"]
    if saved != info.world_size:
        how = "without torchrun" if saved == 1 else f"with torchrun --nproc-per-node {saved}"
        raise FrtcUserError(
            f"checkpoint {folder} was written by a run of {saved} process(es) but this one has "
            f"{info.world_size}; resume {how} (each rank's data stream and RNG state belong to "
            "its rank), or train afresh into another output_dir"
        )


def recipe_mismatch(folder: Path, what: str, changed: Sequence[str]) -> FrtcUserError:
    """The error for a checkpoint that the current recipe cannot load (``what`` does not fit)."""
    since = f"; the recipe changed since then in {', '.join(changed)}" if changed else ""
    recipe = folder.parent.parent / "recipe.yaml"
    return FrtcUserError(
        f"checkpoint {folder} does not fit this recipe ({what}){since}: resume with the recipe "
        f"it was trained with ({recipe}) or train into another output_dir"
    )


def load_checkpoint(
    folder: Path,
    *,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    task: Task,
    info: DistInfo,
    device: torch.device,
    changed: Sequence[str] = (),
) -> dict[str, Any]:
    """Restore weights, optimiser, RNG and task state from ``folder``; return its state JSON
    with this rank's log-window sums under ``"window"`` (empty for a checkpoint without them).

    ``changed``: the recipe keys that differ from the checkpoint's (named when it does not fit).
    """
    state = read_state(folder)
    _check_world_size(folder, state, info)
    try:
        weights = load_file(str(folder / WEIGHTS_FILE), device=str(device))
        opt_tensors = load_file(str(folder / OPTIMIZER_FILE))
        rng = load_file(str(folder / _rng_file(info.rank)))
    except (SafetensorError, OSError) as err:
        raise DamagedCheckpointError(
            f"checkpoint {folder} cannot be read ({err}); {older_checkpoint_hint(folder)}"
        ) from err
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        raise recipe_mismatch(folder, f"its weights: {_first_problem(err)}", changed) from err
    optimizer_from_files(optimizer, opt_tensors, state["optimizer"])
    torch.set_rng_state(rng["torch"])
    if "cuda" in rng and device.type == "cuda":
        torch.cuda.set_rng_state(rng["cuda"], device)
    try:
        task.load_state_dict(state["task"])
    except ValueError as err:  # e.g. the sampler's seed, d_max or episodes differ
        raise recipe_mismatch(folder, str(err), changed) from err
    state["window"] = {
        k.removeprefix(WINDOW_PREFIX): v for k, v in rng.items() if k.startswith(WINDOW_PREFIX)
    }
    return state


def _first_problem(err: RuntimeError) -> str:
    """The first specific line of torch's ``load_state_dict`` error (not its heading)."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return (lines[1:] or lines or ["state_dict mismatch"])[0].rstrip(".")


def restore_replaced(root: Path) -> None:
    """Put back a checkpoint that a killed run had moved aside to replace it.

    Writing a step that exists moves the old ``step_N`` to ``.old-step_N`` before the new one
    moves in; a run killed between the two leaves no ``step_N`` and the complete old one aside.
    Call before choosing the checkpoint to resume from (on the main rank).
    """
    if not root.is_dir():
        return
    for old in root.glob(".old-step_*"):
        final = root / old.name.removeprefix(".old-")
        if not final.exists() and (old / STATE_FILE).is_file():
            old.replace(final)


def remove_partial(root: Path) -> None:
    """Delete the temp folders of checkpoint writes that a killed run left behind."""
    if not root.is_dir():
        return
    for folder in (*root.glob(".tmp-step_*"), *root.glob(".old-step_*")):
        shutil.rmtree(folder, ignore_errors=True)
