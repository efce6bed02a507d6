"""Atomic, pickle-free checkpoints and exact resume.

A checkpoint is a folder ``checkpoints/step_XXXXXXXX/`` (written as ``.tmp-step_...`` and renamed
when complete; ``checkpoints/latest`` names the newest)::

    trainer_state.json        step, world size, optimiser param groups, task (sampler) state
    weights.safetensors       the trainable module's state_dict (what resume loads)
    optimizer.safetensors     optimiser tensors, keys "state.<param index>.<name>"
    rng_rank<r>.safetensors   torch (and CUDA) RNG state of every rank
    model/                    the task's export (for kind adapter: a from_pretrained folder)
"""

from __future__ import annotations

import json
import shutil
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
    """Inverse of :func:`optimizer_to_files`."""
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        _, index, name = key.split(".", 2)
        state.setdefault(int(index), {})[name] = value
    for index, entry in rest["scalars"].items():
        state.setdefault(int(index), {}).update(entry)
    groups = [
        {k: tuple(v) if k == "betas" else v for k, v in group.items()}
        for group in rest["param_groups"]
    ]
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
) -> Path:
    """Write ``root/step_<step>`` atomically (every rank calls it; rank 0 writes the files)."""
    name = f"step_{step:08d}"
    final, tmp = root / name, root / f".tmp-{name}"
    if info.is_main:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
    distributed.barrier(info)
    save_file(_rng_tensors(device), str(tmp / _rng_file(info.rank)))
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
    pointer = root / LATEST_FILE
    if pointer.is_file():
        named = root / pointer.read_text().strip()
        if (named / STATE_FILE).is_file():
            return named
    found = list_checkpoints(root)
    return found[-1] if found else None


def prune(root: Path, keep: int) -> None:
    """Delete all but the ``keep`` newest checkpoints (``keep == 0`` keeps all)."""
    if keep <= 0:
        return
    for old in list_checkpoints(root)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def read_state(folder: Path) -> dict[str, Any]:
    """``trainer_state.json`` of a checkpoint, checked."""
    path = folder / STATE_FILE
    if not path.is_file():
        raise FrtcUserError(
            f"{folder} is not a frtc-train checkpoint (no {STATE_FILE}); pass a "
            "checkpoints/step_* folder or resume=auto"
        )
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise FrtcUserError(f"{path} is corrupt ({err}); resume from an older checkpoint") from err
    if state.get("format") != FORMAT or state.get("version") != VERSION:
        raise FrtcUserError(f"{path} is not a version-{VERSION} {FORMAT}")
    return state


def load_checkpoint(
    folder: Path,
    *,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    task: Task,
    info: DistInfo,
    device: torch.device,
) -> dict[str, Any]:
    """Restore weights, optimiser, RNG and task state from ``folder``; return its state JSON."""
    state = read_state(folder)
    if state["world_size"] != info.world_size:
        raise FrtcUserError(
            f"checkpoint {folder} was written by {state['world_size']} processes but this run "
            f"has {info.world_size}; resume with the same number or set resume=never"
        )
    try:
        weights = load_file(str(folder / WEIGHTS_FILE), device=str(device))
        opt_tensors = load_file(str(folder / OPTIMIZER_FILE))
        rng = load_file(str(folder / _rng_file(info.rank)))
    except (SafetensorError, OSError) as err:
        raise FrtcUserError(
            f"checkpoint {folder} cannot be read ({err}); use an older one"
        ) from err
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0]
        raise FrtcUserError(
            f"checkpoint {folder} does not fit this recipe's model ({first}); use the recipe it "
            "was trained with (its recipe.yaml) or set resume=never"
        ) from err
    optimizer_from_files(optimizer, opt_tensors, state["optimizer"])
    torch.set_rng_state(rng["torch"])
    if "cuda" in rng and device.type == "cuda":
        torch.cuda.set_rng_state(rng["cuda"], device)
    task.load_state_dict(state["task"])
    return state
