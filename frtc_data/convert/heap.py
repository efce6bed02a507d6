"""Keep Python's cyclic garbage collector off the objects that predate a conversion pass."""

from __future__ import annotations

import contextlib
import gc
import threading
from collections.abc import Iterator

_lock = threading.Lock()
_depth = 0  # frozen_heap blocks open in this process


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Within the block the collector ignores every object that existed before it.

    A converter process holds ~0.5 M long-lived objects (LeRobot, torch, PyAV, rosbags); a
    full collection walks all of them with every thread stopped (0.3-0.7 s under load, a
    few per minute of recording). ``gc.freeze`` moves them out of the collector's
    generations for the block, so collections scan only the pass's own objects; when the
    outermost block ends ``gc.unfreeze`` hands every frozen object back to the collector
    (objects a caller froze on purpose included). Garbage is collected as before, only
    later for objects that were alive when the block began.
    """
    global _depth
    with _lock:
        _depth += 1
        if _depth == 1:
            gc.freeze()
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                gc.unfreeze()
