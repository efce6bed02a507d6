"""Deployment: a frozen policy + an exported adapter, driven from a robot's control loop.

:mod:`.futurertc` (:class:`FutureRTCRuntime`: chunks aligned to execution time in every mode)
and :mod:`.rtc` (real-time chunking guidance, the ``rtc`` mode's sampler).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from frtc_train.runtime.futurertc import FutureRTCRuntime, Plan

__all__ = ["FutureRTCRuntime", "Plan"]


def __getattr__(name: str) -> Any:
    """``FutureRTCRuntime`` and ``Plan``, imported on first use: the package's torch-free
    modules (:mod:`.modes`, which command-line parsers read) must not pull in torch."""
    if name in __all__:
        from frtc_train.runtime import futurertc

        return getattr(futurertc, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
