"""Sharding ``cache-latents`` across ``torchrun`` processes (gloo; used for barriers only)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch
import torch.distributed as dist

from frtc_data.cache.source import SourceEpisode
from frtc_data.devices import checked_device

# ranks wait for the slowest one at the final barrier: allow long shards
_BARRIER_TIMEOUT = timedelta(hours=48)


@dataclass(frozen=True)
class Ranks:
    """This process's place in the run."""

    rank: int
    world: int
    local_rank: int

    @property
    def is_main(self) -> bool:
        """True on rank 0 (which creates and finalises the cache)."""
        return self.rank == 0


def init_ranks() -> Ranks:
    """Join the ``torchrun`` group when ``WORLD_SIZE`` > 1; single process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo", timeout=_BARRIER_TIMEOUT)
    rank = int(os.environ.get("RANK", "0")) if world > 1 else 0
    return Ranks(rank, world, int(os.environ.get("LOCAL_RANK", "0")))


def barrier(ranks: Ranks) -> None:
    """Wait for every rank (no-op in a single process)."""
    if ranks.world > 1:
        dist.barrier()


def shutdown(ranks: Ranks) -> None:
    """Leave the process group."""
    if ranks.world > 1 and dist.is_initialized():
        dist.destroy_process_group()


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
