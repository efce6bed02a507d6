"""What a robot loop hands :class:`~frtc_train.runtime.futurertc.FutureRTCRuntime`, checked.

Each function takes what a caller may reasonably pass (numpy arrays, CPU torch tensors, lists;
any float dtype) and returns the one layout the runtime computes with, or raises a
:class:`~frtc_data.errors.FrtcUserError` of one line that names the input, the problem and the
fix. Nothing here guesses: a frame in another layout or dtype is refused with the conversion to
apply, not converted.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from frtc_data.errors import FrtcUserError

NUMPY_FLOATS = (torch.float16, torch.float32, torch.float64)  # float tensors numpy can hold


def as_array(name: str, value: Any) -> np.ndarray:
    """``value`` (numpy, torch, list) as a numpy array; a CUDA tensor is copied to the CPU, a
    float tensor of a width numpy lacks (bfloat16, float8) is widened to float32."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu()
        if value.is_floating_point() and value.dtype not in NUMPY_FLOATS:
            value = value.float()
        return value.numpy()
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as err:
        raise FrtcUserError(f"{name} is not an array ({err}); pass a numpy array") from err


def count(name: str, value: Any, minimum: int, unit: str = " of control steps") -> int:
    """An integer argument (an integral float is fine, a bool or 4.5 is not)."""
    ok = isinstance(value, numbers.Integral) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, bool) or not ok:
        raise FrtcUserError(f"{name} must be a whole number{unit}, got {value!r}")
    if int(value) < minimum:
        raise FrtcUserError(f"{name} must be >= {minimum}, got {int(value)}")
    return int(value)


def _finite(name: str, values: np.ndarray, what: str) -> np.ndarray:
    """``values`` as float32, refusing a non-finite entry (named by its index)."""
    if not np.issubdtype(values.dtype, np.number) or np.iscomplexobj(values):
        raise FrtcUserError(f"{name} holds {values.dtype} values; pass real numbers")
    with np.errstate(over="ignore"):  # a value beyond float32 becomes inf, refused below
        out = values.astype(np.float32)
    bad = np.argwhere(~np.isfinite(out))
    if bad.size:
        where = ", ".join(str(int(i)) for i in bad[0])
        raise FrtcUserError(
            f"{name} has a non-finite value ({values[tuple(bad[0])]}) at index [{where}]; {what}"
        )
    return out


def check_state(state: Any, width: int) -> np.ndarray:
    """``[S]`` (or ``[1, S]``) -> float32 ``[S]``."""
    x = as_array("state", state)
    if x.ndim == 2 and x.shape[0] == 1:
        x = x[0]
    if x.ndim != 1 or x.shape[0] != width:
        raise FrtcUserError(
            f"state has shape {list(x.shape)} but the policy reads one state of {width} values "
            f"([{width}]); pass the observation's state vector of step g"
        )
    return _finite("state", x, "check the robot's sensors (a NaN state gives a nonsense chunk)")


def check_actions(name: str, actions: Any, width: int) -> np.ndarray:
    """``[d, A]`` (or ``[1, d, A]``, one ``[A]`` action, an empty list) -> float32 ``[d, A]``."""
    x = as_array(name, actions)
    if x.size == 0 and x.ndim <= 2:
        return np.zeros((0, width), np.float32)
    if x.ndim == 1 and x.shape[0] == width:
        x = x[None]
    if x.ndim == 3 and x.shape[0] == 1:
        x = x[0]
    if x.ndim != 2 or x.shape[1] != width:
        raise FrtcUserError(
            f"{name} has shape {list(x.shape)} but the policy's actions have {width} values "
            f"([d, {width}], one row per control step)"
        )
    return _finite(name, x, "pass the actions the robot really executes")


def check_frame(key: str, frame: Any) -> np.ndarray:
    """One camera's frame: uint8 ``[H, W, 3]`` (RGB, channels last), returned contiguous."""
    x = as_array(f"camera '{key}'", frame)
    shape = list(x.shape)
    if x.ndim == 3 and x.shape[0] == 3 and x.shape[-1] != 3:
        raise FrtcUserError(
            f"camera '{key}': the frame is channels-first {shape}; pass [H, W, 3] "
            "(frame.transpose(1, 2, 0))"
        )
    if x.ndim != 3 or x.shape[-1] != 3 or min(x.shape) < 1:
        raise FrtcUserError(
            f"camera '{key}': the frame has shape {shape}; pass one RGB image as uint8 [H, W, 3]"
        )
    if x.dtype != np.uint8:
        hint = "(frame * 255).round().astype(np.uint8) for floats in [0, 1]"
        if not np.issubdtype(x.dtype, np.floating):
            hint = "frame.astype(np.uint8) when its values are 0..255"
        raise FrtcUserError(f"camera '{key}': the frame is {x.dtype}, not uint8; pass {hint}")
    return np.ascontiguousarray(x)


def check_images(images: Any, cameras: list[str]) -> Mapping[str, Any]:
    """One observation's frames: a mapping camera key -> frame (checked by :func:`check_frame`)."""
    if not isinstance(images, Mapping):
        raise FrtcUserError(
            f"images is {type(images).__name__}, not a dict of camera key -> uint8 [H, W, 3] "
            f"frame; pass {{{', '.join(repr(c) + ': frame' for c in cameras)}}}"
        )
    return images


def check_task(task: Any) -> str | None:
    """The language instruction of one chunk: a string, or None for the policy's default."""
    if task is not None and not isinstance(task, str):
        raise FrtcUserError(
            f"task is {task!r} ({type(task).__name__}); pass the instruction as a string, or "
            "None for the policy's default"
        )
    return task
