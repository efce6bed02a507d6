"""Worker pools that end with their command: Ctrl-C, ``kill`` and a failure stop every worker.

Three pieces every command with a process pool uses (convert, record-env, validate):
:func:`sigterm_interrupts` (SIGTERM raises ``KeyboardInterrupt`` like Ctrl-C),
:func:`sigint_blocked` (workers started inside it never see a terminal's Ctrl-C, so only the
parent reacts, once) and :func:`stop_workers` (end a pool's workers now, not after its queue).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from types import FrameType


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (``kill``, a job scheduler, ``docker stop``) interrupts like Ctrl-C, so the
    partial outputs and the worker processes are cleaned up instead of left behind."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def sigint_blocked() -> Iterator[None]:
    """Block SIGINT while worker processes start: they inherit the signal mask, so a Ctrl-C at
    the terminal (sent to every process of the group) never reaches them and they print no
    traceback; this process gets it as soon as the block ends (a blocked signal waits, it is
    not lost) and then ends the workers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """End the workers of a failed or interrupted run and wait until they are gone.

    Left alone, the pool would let every queued job run to its end (``shutdown`` waits) and a
    parent killed by SIGTERM would leave them running as orphans, writing into a folder it
    was about to remove.
    """
    processes = list((pool._processes or {}).values())  # no public handle before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=30)
        if process.is_alive():
            process.kill()
            process.join()
