"""Deployment: a frozen policy + an exported adapter, driven from a robot's control loop.

:mod:`.futurertc` (:class:`FutureRTCRuntime`: chunks aligned to execution time in every mode)
and :mod:`.rtc` (real-time chunking guidance, the ``rtc`` mode's sampler).
"""

from frtc_train.runtime.futurertc import FutureRTCRuntime, Plan

__all__ = ["FutureRTCRuntime", "Plan"]
