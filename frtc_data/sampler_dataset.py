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

from frtc_data.cache.format import LatentCache
from frtc_data.sampler import DelaySampler, _integer, _positive


class DelayBatches(IterableDataset):
    """Batches ``[start_step, start_step + num_batches)`` of one (seed, epoch, rank) stream.

    Use with ``DataLoader(dataset, batch_size=None, num_workers=n)``; ``num_batches=None``
    means endless. Sampler keyword arguments are those of :class:`DelaySampler`.
    """

    def __init__(
        self,
        cache_root: str | Path | LatentCache,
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
        if num_batches is not None:
            num_batches = _integer("num_batches", num_batches, 0)
        # checked here: in a worker a bad value would surface as that worker's traceback
        self.batch_size = _positive("batch_size", batch_size)
        self.epoch = _integer("epoch", epoch, 0)
        self.start_step = _integer("start_step", start_step, 0)
        self.num_batches = num_batches
        opened = cache_root if isinstance(cache_root, LatentCache) else None
        # each worker opens the folder the way the caller did (require_complete included)
        if isinstance(cache_root, LatentCache):
            self.cache_root, self.require_complete = cache_root.root, cache_root.require_complete
        else:
            self.cache_root, self.require_complete = Path(cache_root), True
        self.options: dict[str, Any] = dict(
            sampler_options, d_max=d_max, chunk_size=chunk_size, episodes=episodes
        )
        self._open(opened)  # validate every argument in the parent

    def _open(self, cache: LatentCache | None = None) -> DelaySampler:
        if cache is None:
            cache = LatentCache(self.cache_root, require_complete=self.require_complete)
        return DelaySampler(cache, **self.options)

    def __len__(self) -> int:
        """``num_batches`` (a ``TypeError`` for an endless stream, as ``len`` of one)."""
        if self.num_batches is None:
            raise TypeError("an endless DelayBatches (num_batches=None) has no length")
        return self.num_batches

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        sampler = self._open()
        stop = None if self.num_batches is None else self.start_step + self.num_batches
        for step in itertools.count(self.start_step + worker, workers):
            if stop is not None and step >= stop:
                return
            yield sampler.draw(self.batch_size, step, self.epoch)
