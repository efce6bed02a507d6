"""The runtime's execution modes by name (no torch: command-line parsers list them)."""

from __future__ import annotations

RUNTIME_MODES = ("futurertc", "scm", "vlash", "stale", "naive_async", "rtc", "futurertc_rtc")
ADAPTER_MODES = ("futurertc", "scm", "futurertc_rtc")  # those that run the adapter
GUIDED_MODES = ("rtc", "futurertc_rtc")  # guided toward the pending actions (RTC)
SHIFTED_MODES = ("naive_async", "rtc")  # execute A[d:d+K] of a chunk from the stale pair
MIXED_PARTS = ("robot", "objects")  # the part of the scene a mixed reveal shows at the handoff
