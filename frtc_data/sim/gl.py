"""Headless OpenGL backend selection for MuJoCo rendering (egl, falling back to osmesa).

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so the backend
is chosen here before that import, and :func:`import_mujoco` is the one place frtc imports it.
A backend whose libraries are broken makes ``import mujoco`` itself fail; then MuJoCo is imported
with rendering disabled, physics keeps working, and the first render raises the reason.
"""

from __future__ import annotations

import ctypes.util
import importlib
import os
import sys
from types import ModuleType

from frtc_data.errors import FrtcUserError

_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}


def select_gl_backend() -> str:
    """Set ``MUJOCO_GL`` to ``egl`` if libEGL is found, else ``osmesa``; keep a user's choice.

    Returns the backend name. Has no effect once ``mujoco`` has been imported with another value.
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    for backend, library in _LIBRARIES.items():
        if ctypes.util.find_library(library) is not None:
            os.environ["MUJOCO_GL"] = backend
            return backend
    os.environ["MUJOCO_GL"] = "egl"
    return "egl"


_import_error: BaseException | None = None


def import_mujoco() -> ModuleType:
    """Import ``mujoco`` with the chosen backend, else with rendering disabled (see module doc)."""
    global _import_error
    try:
        return importlib.import_module("mujoco")
    except Exception as err:  # a broken GL stack fails inside mujoco's own import
        if "mujoco._structs" not in sys.modules:
            raise
        _import_error = err
    for name in [m for m in sys.modules if m.split(".")[0] in ("mujoco", "OpenGL")]:
        if not name.startswith("mujoco._"):  # compiled extensions stay loaded
            del sys.modules[name]
    os.environ["MUJOCO_GL"] = "disable"
    return importlib.import_module("mujoco")


def gl_error(err: BaseException) -> FrtcUserError:
    """Turn a failed GL context creation into one line saying what to try."""
    backend = BACKEND
    if _import_error is not None:
        err = _import_error
    other = "osmesa" if backend != "osmesa" else "egl"
    package = {"egl": "libegl1", "osmesa": "libosmesa6"}[other]
    return FrtcUserError(
        f"cannot create a headless OpenGL context with MUJOCO_GL={backend!r} "
        f"({type(err).__name__}: {err}); try MUJOCO_GL={other} (apt install {package}); "
        "physics without cameras (SimConfig(render=False), frtc-data replay) still works"
    )


BACKEND = select_gl_backend()
