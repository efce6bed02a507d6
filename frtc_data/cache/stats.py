"""Per-dimension statistics of a cache (``stats.json``).

Layout::

    {"state":   {"mean": [S], "std": [S], "min": [S], "max": [S], "count": N},
     "action":  {... [A] ...},
     "latents": {"<camera key>": {"mean": [D], "std": [D], "min": [D], "max": [D],
                                  "count": N * T}}}

Latent statistics are per channel ``D`` over every frame and token, computed from the stored
(float16 / bfloat16) values. They are accumulated per episode in float64 and combined in
episode order, so a resumed or sharded build gives the same bytes as a single run.
``std`` is the population standard deviation.

Per-episode latent moments (so statistics of any subset of episodes, e.g. the training split
without the held-out episodes, are exact) are kept next to it::

    latent_moments/<camera key>.npy   [E, 1 + 2 D] float64, rows in manifest episode order:
                                      count, sum over its frames and tokens, sum of squares
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MOMENTS_DIR = "latent_moments"


@dataclass
class Moments:
    """Sufficient statistics of ``[n, dim]`` samples (float64)."""

    count: int
    total: np.ndarray  # [dim] sum
    total_sq: np.ndarray  # [dim] sum of squares
    low: np.ndarray  # [dim] min
    high: np.ndarray  # [dim] max

    @classmethod
    def of(cls, samples: np.ndarray) -> Moments:
        """Moments of ``samples`` ``[n, dim]`` (any float dtype)."""
        x = np.asarray(samples, dtype=np.float64)
        return cls(int(x.shape[0]), x.sum(0), np.square(x).sum(0), x.min(0), x.max(0))

    def merge(self, other: Moments) -> Moments:
        """Moments of both sample sets."""
        return Moments(
            self.count + other.count,
            self.total + other.total,
            self.total_sq + other.total_sq,
            np.minimum(self.low, other.low),
            np.maximum(self.high, other.high),
        )

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """Named arrays for ``np.savez``."""
        return {
            f"{prefix}.count": np.array(self.count),
            f"{prefix}.total": self.total,
            f"{prefix}.total_sq": self.total_sq,
            f"{prefix}.low": self.low,
            f"{prefix}.high": self.high,
        }

    @classmethod
    def from_arrays(cls, arrays: Any, prefix: str) -> Moments:
        """Inverse of :meth:`to_arrays`."""
        return cls(
            int(arrays[f"{prefix}.count"]),
            arrays[f"{prefix}.total"],
            arrays[f"{prefix}.total_sq"],
            arrays[f"{prefix}.low"],
            arrays[f"{prefix}.high"],
        )

    def summary(self) -> dict[str, Any]:
        """``{"mean", "std", "min", "max", "count"}`` as JSON lists."""
        mean = self.total / self.count
        var = np.maximum(self.total_sq / self.count - np.square(mean), 0.0)
        return {
            "mean": mean.tolist(),
            "std": np.sqrt(var).tolist(),
            "min": self.low.tolist(),
            "max": self.high.tolist(),
            "count": self.count,
        }


def moments_path(root: Path, camera_key: str) -> Path:
    """File of one camera's per-episode latent moments."""
    return Path(root) / MOMENTS_DIR / f"{camera_key}.npy"


def pack_moments(parts: Sequence[Moments]) -> np.ndarray:
    """Per-episode moments -> ``[E, 1 + 2 D]`` float64 (count, sum, sum of squares)."""
    return np.stack([np.concatenate([[float(m.count)], m.total, m.total_sq]) for m in parts])


def summary_of_rows(packed: np.ndarray, rows: Sequence[int]) -> dict[str, Any]:
    """``{"mean", "std", "count"}`` over the episodes at ``rows`` of a packed array."""
    chosen = np.asarray(packed, np.float64)[np.asarray(rows, np.int64)]
    dim = (chosen.shape[1] - 1) // 2
    count = float(chosen[:, 0].sum())
    mean = chosen[:, 1 : 1 + dim].sum(0) / count
    var = np.maximum(chosen[:, 1 + dim :].sum(0) / count - np.square(mean), 0.0)
    return {"mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": int(count)}


@dataclass(frozen=True)
class NonFinite:
    """Where a column ``[N, dim]`` holds NaN or inf: how many values, the first one's row and
    dimension, and which rows hold any (bool ``[N]``)."""

    count: int
    row: int
    dim: int
    rows: np.ndarray


def nonfinite(values: np.ndarray, block: int = 1 << 20) -> NonFinite | None:
    """The NaN and inf values of ``values [N, ...]`` (None when every value is finite), read
    ``block`` rows at a time, so a memory-mapped column is never loaded whole."""
    rows = np.zeros(len(values), dtype=bool)
    count, first = 0, (0, 0)
    for start in range(0, len(values), block):
        chunk = np.asarray(values[start : start + block])
        bad = ~np.isfinite(chunk.reshape(len(chunk), -1))
        if bad.any() and not count:
            r, d = np.argwhere(bad)[0]
            first = (start + int(r), int(d))
        count += int(bad.sum())
        rows[start : start + len(bad)] = bad.any(axis=1)
    return NonFinite(count, *first, rows) if count else None
