"""Sharding ``cache-latents`` across ``torchrun`` processes.

The ranks meet through the launcher's key-value store (``env://``: torchrun's TCPStore) and
nothing else: a barrier polls a counter in it, and a rank that fails (a refused ``--output``
on rank 0, an unreadable video in rank 1's shard, Ctrl-C) posts its one-line error there.
Every other rank stops at its next check (each barrier poll, each encoded batch) with that
same error, so no rank waits at a barrier until the launcher kills it, and all of them exit
with the message.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import timedelta

import torch
import torch.distributed as dist

from frtc_data.cache.source import SourceEpisode
from frtc_data.devices import checked_device
from frtc_data.errors import FrtcUserError, one_line

_STORE_TIMEOUT = timedelta(minutes=10)  # to reach the store (never a wait for other ranks)
_POLL_S = 0.05  # how often a waiting rank looks at the store
_STOP_WAIT_S = 30.0  # how long a failed rank waits for the others to stop with it
_PREFIX = "frtc-cache-latents/"
_STOP = "stop"  # the first failure's one-line message
_STOPPED = "stopped"  # ranks that have stopped after a failure
_EXITING = "exiting"  # ranks at their exit after a failure
_LEFT = "left"  # ranks that have passed the last barrier of a successful run
_runs = 0  # build_cache runs of this process that joined a store


class PeerFailedError(FrtcUserError):
    """Another rank of the run failed; the message is that rank's error."""


@dataclass
class Ranks:
    """This process's place in the run."""

    rank: int
    world: int
    local_rank: int
    store: dist.Store | None = field(default=None, repr=False)  # shared by the ranks
    barriers: int = 0  # barriers passed so far (each one counts in its own key)

    @property
    def is_main(self) -> bool:
        """True on rank 0 (which creates and finalises the cache)."""
        return self.rank == 0


def init_ranks() -> Ranks:
    """Join the ``torchrun`` run's store when ``WORLD_SIZE`` > 1; single process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Ranks(0, 1, 0)
    if dist.is_initialized():  # called from a program that joined its group itself
        store = dist.distributed_c10d._get_default_store()
        return Ranks(dist.get_rank(), dist.get_world_size(), local_rank_of_env(), _ours(store))
    try:
        store, rank, world = next(dist.rendezvous("env://", timeout=_STORE_TIMEOUT))
    except ValueError as err:  # WORLD_SIZE without the rest of torchrun's environment
        raise FrtcUserError(
            f"WORLD_SIZE={world} is set but this is not a torchrun rank ({one_line(err)}): "
            "launch the sharded run with 'torchrun --nproc-per-node N -m frtc_data.cli.main "
            "cache-latents …', or unset WORLD_SIZE"
        ) from err
    return Ranks(rank, world, local_rank_of_env(), _ours(store))


def local_rank_of_env() -> int:
    """``LOCAL_RANK`` (torchrun sets it; 0 otherwise)."""
    return int(os.environ.get("LOCAL_RANK", "0"))


def _ours(store: dist.Store) -> dist.Store:
    """This run's keys, apart from anything else in the store (and from an earlier
    ``build_cache`` of the same processes: every rank counts its runs alike)."""
    global _runs
    _runs += 1
    return dist.PrefixStore(f"{_PREFIX}{_runs}/", store)


@contextlib.contextmanager
def _reaching_store(ranks: Ranks) -> Iterator[None]:
    """Turn a lost store (the launcher that hosts it was killed) into a one-line error."""
    try:
        yield
    except dist.DistError as err:
        ranks.store = None  # nobody left to tell
        raise FrtcUserError(
            f"cache-latents lost contact with the other ranks ({one_line(err, 120)}): the "
            "torchrun launcher or a rank was stopped; stop any rank still running, then run "
            "the same command again (it resumes)"
        ) from err


def check(ranks: Ranks) -> None:
    """Raise :class:`PeerFailedError` when another rank has failed (one store round trip)."""
    if ranks.store is None:
        return
    with _reaching_store(ranks):
        if ranks.store.check([_STOP]):
            raise PeerFailedError(ranks.store.get(_STOP).decode())


def barrier(ranks: Ranks) -> None:
    """Wait for every rank (no-op in a single process); :class:`PeerFailedError` when one failed."""
    if ranks.store is None:
        return
    ranks.barriers += 1
    key = f"barrier-{ranks.barriers}"
    with _reaching_store(ranks):
        ranks.store.add(key, 1)
        while ranks.store.add(key, 0) < ranks.world:
            check(ranks)
            time.sleep(_POLL_S)


def stop(ranks: Ranks, err: BaseException) -> None:
    """This rank ends with ``err``: post it for the others (the first failure's message wins)
    and wait, at most ``_STOP_WAIT_S``, until every rank has stopped, so that the launcher
    ends none of them before it has printed the error."""
    if ranks.store is None:
        return
    try:
        if not isinstance(err, PeerFailedError):
            ranks.store.compare_set(_STOP, "", failure_message(err, ranks))
        _wait_for_all(ranks.store, _STOPPED, ranks.world)
    except (RuntimeError, OSError):  # the store is gone (its host ended): nobody to tell
        return
    # and exit together, once each has printed its error: the launcher ends the others as
    # soon as one rank's process is gone
    atexit.register(_exit_together, ranks.store, ranks.world)


def _wait_for_all(store: dist.Store, key: str, world: int) -> None:
    """Count this rank in ``key`` and wait (at most ``_STOP_WAIT_S``) until all ``world`` are."""
    store.add(key, 1)
    deadline = time.monotonic() + _STOP_WAIT_S
    while store.add(key, 0) < world and time.monotonic() < deadline:
        time.sleep(_POLL_S)


def _exit_together(store: dist.Store, world: int) -> None:
    """At exit after a failure: wait until every rank is exiting (a Ctrl-C cuts it short)."""
    with contextlib.suppress(RuntimeError, OSError, KeyboardInterrupt):
        _wait_for_all(store, _EXITING, world)


def failure_message(err: BaseException, ranks: Ranks) -> str:
    """The one line the other ranks end with when this rank ends with ``err``."""
    if isinstance(err, FrtcUserError):
        return str(err)
    if isinstance(err, KeyboardInterrupt):
        return (
            f"cache-latents was interrupted on rank {ranks.rank}: run the same command again "
            "to resume (the episodes finished so far are kept)"
        )
    return (
        f"rank {ranks.rank} failed with {type(err).__name__}: {one_line(err, 300)} (its "
        "traceback is above); the episodes finished so far are kept, rerun to resume"
    )


def shutdown(ranks: Ranks) -> None:
    """Leave the run: rank 0 waits until the others are past the last barrier (a store that
    rank 0 hosts, outside torchrun, goes with its process)."""
    if ranks.store is None:
        return
    try:
        if ranks.store.check([_STOP]):
            return
        ranks.store.add(_LEFT, 1)
        deadline = time.monotonic() + _STOP_WAIT_S
        while ranks.is_main and ranks.store.add(_LEFT, 0) < ranks.world:
            if time.monotonic() > deadline or ranks.store.check([_STOP]):
                return
            time.sleep(_POLL_S)
    except (RuntimeError, OSError):
        pass


def shard(episodes: list[SourceEpisode], ranks: Ranks) -> list[SourceEpisode]:
    """This rank's contiguous run of ``episodes``, balanced by frame count.

    Contiguous runs keep each rank's decoding sequential within the shared video files.
    """
    if ranks.world == 1:
        return list(episodes)
    total = sum(e.length for e in episodes)
    lo, hi = total * ranks.rank / ranks.world, total * (ranks.rank + 1) / ranks.world
    mine, seen = [], 0
    for episode in episodes:
        middle = seen + episode.length / 2  # an episode belongs to the rank holding its middle
        if lo <= middle < hi:
            mine.append(episode)
        seen += episode.length
    return mine


def rank_device(device: str, ranks: Ranks) -> torch.device:
    """The compute device of this rank: ``auto`` picks CUDA when present; ranks get their GPU."""
    return checked_device(device, local_rank=ranks.local_rank, per_rank=ranks.world > 1)
