"""A ``torch.utils.data.IterableDataset`` over :class:`DelaySampler` batches, for workers.

Worker ``w`` of ``n`` produces batches ``start + w, start + w + n, ...``; a ``DataLoader``
with ``batch_size=None`` interleaves workers in order, so the stream is the same batch
sequence as :meth:`DelaySampler.batch` for any number of workers. Each worker opens the
cache itself (memmaps are never pickled).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from torch.utils.data import IterableDataset, get_worker_info

from frtc_data.sampler import DelaySampler


class DelayBatches(IterableDataset):
    """Batches ``[start_step, start_step + num_batches)`` of one (seed, epoch, rank) stream.

    Use with ``DataLoader(dataset, batch_size=None, num_workers=n)``; ``num_batches=None``
    means endless. Sampler keyword arguments are those of :class:`DelaySampler`.
    """

    def __init__(
        self,
        cache_root: str | Path,
        *,
        batch_size: int,
        d_max: int,
        chunk_size: int,
        epoch: int = 0,
        start_step: int = 0,
        num_batches: int | None = None,
        episodes: Sequence[int] | None = None,
        **sampler_options: Any,
    ) -> None:
        super().__init__()
        if num_batches is not None and num_batches < 0:
            raise ValueError(f"num_batches must be >= 0 or None, got {num_batches!r}")
        self.cache_root = Path(cache_root)
        self.batch_size, self.epoch, self.start_step = batch_size, epoch, start_step
        self.num_batches = num_batches
        self.options: dict[str, Any] = dict(
            sampler_options, d_max=d_max, chunk_size=chunk_size, episodes=episodes
        )
        DelaySampler(self.cache_root, **self.options)  # validate arguments in the parent

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        sampler = DelaySampler(self.cache_root, **self.options)
        stop = None if self.num_batches is None else self.start_step + self.num_batches
        for step in itertools.count(self.start_step + worker, workers):
            if stop is not None and step >= stop:
                return
            yield sampler.draw(self.batch_size, step, self.epoch)
