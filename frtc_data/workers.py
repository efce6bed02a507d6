"""Worker pools that end with their command: Ctrl-C, ``kill`` and a failure stop every worker.

Three pieces every command with a process pool uses (convert, record-env, record-sim, validate):
:func:`sigterm_interrupts` (SIGTERM and SIGHUP raise ``KeyboardInterrupt`` like Ctrl-C),
:func:`sigint_blocked` (workers started inside it never see a terminal's Ctrl-C, so only the
parent reacts, once) and :func:`stop_workers` (end a pool's workers now, not after its queue);
:func:`interrupts_deferred` keeps a short commit step (renames into place) from being cut in two.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from types import FrameType


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (``kill``, a job scheduler, ``docker stop``) and SIGHUP (a closed terminal or
    ssh session, ``kill -HUP``) interrupt like Ctrl-C, so the partial outputs and the worker
    processes are cleaned up instead of left behind. SIGHUP only while its default action is
    in force: under ``nohup`` (ignored) it stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    owner = os.getpid()

    def interrupt(signum: int, frame: FrameType | None) -> None:
        del frame
        if os.getpid() != owner:  # a forked worker that inherited it, ended by stop_workers:
            signal.signal(signum, signal.SIG_DFL)  # end by the signal, without a traceback of
            os.kill(os.getpid(), signum)  # KeyboardInterrupt above the parent's one line
            return
        raise KeyboardInterrupt

    caught = [signal.SIGTERM]
    if signal.getsignal(signal.SIGHUP) == signal.SIG_DFL:
        caught.append(signal.SIGHUP)
    previous = {s: signal.signal(s, interrupt) for s in caught}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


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


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C, SIGTERM and SIGHUP back while the block runs (a few renames that put a
    finished output in place: cut in two, the old output would be gone and the new one only
    half there); one that came meanwhile acts when the block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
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
