"""The one check of a torch device name that every verb takes (``--device``, ``device=``)."""

from __future__ import annotations

import torch

from frtc_data.errors import FrtcUserError


def checked_device(
    name: str | torch.device | None, *, local_rank: int = 0, per_rank: bool = False
) -> torch.device:
    """``name`` as a device this machine has: ``auto``/None is CUDA when present, else the CPU.

    ``per_rank``: an unindexed ``cuda`` becomes ``cuda:<local_rank>`` (one GPU per rank).
    A name torch does not know, CUDA where there is none, and a GPU index past the last are
    one-line user errors.
    """
    if name is None or name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise FrtcUserError(
            f"device '{name}' is not a torch device: use auto, cpu, cuda or cuda:N"
        ) from err
    if device.type != "cuda":
        return device
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0:
        raise FrtcUserError(f"device '{name}' asked for, but CUDA is not available here: use cpu")
    if device.index is None and per_rank:
        device = torch.device("cuda", local_rank)
    if device.index is not None and device.index >= count:
        raise FrtcUserError(
            f"device '{device}' asked for, but this machine has {count} CUDA device(s): "
            f"use cuda:0 .. cuda:{count - 1}"
        )
    return device
