"""Headless OpenGL backend selection for MuJoCo rendering (egl, falling back to osmesa).

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so
:func:`select_gl_backend` must run before that import; every module of ``frtc_data.sim`` that
imports ``mujoco`` imports this module first.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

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


def gl_error(err: BaseException) -> FrtcUserError:
    """Turn a failed GL context creation into one line saying what to try."""
    backend = os.environ.get("MUJOCO_GL", "")
    other = "osmesa" if backend != "osmesa" else "egl"
    imported_late = "mujoco" in sys.modules and backend not in _LIBRARIES
    hint = " (mujoco was imported before frtc_data.sim chose a backend)" if imported_late else ""
    return FrtcUserError(
        f"cannot create a headless OpenGL context with MUJOCO_GL={backend!r}{hint}: {err}; "
        f"try MUJOCO_GL={other} (needs libEGL or libOSMesa, e.g. apt install libegl1 or "
        "libosmesa6) or record without cameras"
    )


BACKEND = select_gl_backend()
