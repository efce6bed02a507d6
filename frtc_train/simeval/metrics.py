"""Per-episode and per-(mode, delay) metrics of asynchronous execution.

Kinematics are finite differences of the *executed* joint targets ``a [T, A]`` (the actions
under absolute control, reported joints + action under relative control; raw units, L2 norm
over the joints): velocity ``(a[t] - a[t-1]) * fps``, acceleration and jerk the
second and third backward differences times ``fps^2`` and ``fps^3``. A difference at ``t``
(using ``a[t-n..t]``) is *at a boundary* when that window contains a segment start ``b``
(``t - n < b <= t``: a new chunk, or a sync hold beginning), else *inside* a chunk.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from frtc_train.simeval.loop import EpisodeTrace
from frtc_train.simeval.sync_eval import wilson_interval

ORDERS = {"velocity": 1, "acceleration": 2, "jerk": 3}
PROFILED = ("velocity", "acceleration")
# per-chunk errors against the oracle's frame and state at the handoff: what the policy was
# conditioned on, and what the captured (stale) frame and state alone would have been
CHUNK_ERRORS = ("latent_error", "state_error", "stale_latent_error", "stale_state_error")


def difference_norms(actions: np.ndarray, order: int, fps: float) -> np.ndarray:
    """``[T - order]`` norms of the ``order``-th backward difference; entry ``j`` is at step
    ``t = j + order``."""
    if len(actions) <= order:
        return np.zeros(0)
    diff = np.diff(actions, n=order, axis=0) * float(fps) ** order
    return np.linalg.norm(diff, axis=1)


def boundary_mask(length: int, order: int, boundaries: list[int]) -> np.ndarray:
    """``[length - order]`` True where the difference window spans a segment start (> 0)."""
    mask = np.zeros(max(length - order, 0), dtype=bool)
    for b in boundaries:
        if b <= 0:
            continue
        lo, hi = max(b - order, 0), min(b - 1, length - order - 1)  # window j..j+order holds b
        mask[lo : hi + 1] = True
    return mask


def kinematic_sums(trace: EpisodeTrace, fps: float) -> dict[str, float]:
    """Sums and counts ``{<name>_{boundary,inside}_{sum,n}}`` (pooled across episodes later)."""
    actions = trace.target_array()
    out: dict[str, float] = {}
    for name, order in ORDERS.items():
        norms = difference_norms(actions, order, fps)
        mask = boundary_mask(len(actions), order, trace.boundaries)
        for where, sel in (("boundary", mask), ("inside", ~mask)):
            out[f"{name}_{where}_sum"] = float(norms[sel].sum())
            out[f"{name}_{where}_n"] = int(sel.sum())
    return out


def boundary_profile(trace: EpisodeTrace, fps: float, window: int) -> dict[str, list[float]]:
    """Sums and counts of each profiled quantity at offsets ``-window..window`` of every
    segment start ``b > 0`` (offset ``o`` = the difference at step ``b + o``)."""
    actions = trace.target_array()
    out: dict[str, list[float]] = {}
    for name in PROFILED:
        order = ORDERS[name]
        norms = difference_norms(actions, order, fps)
        sums, counts = np.zeros(2 * window + 1), np.zeros(2 * window + 1)
        for b in trace.boundaries:
            if b <= 0:
                continue
            for o in range(-window, window + 1):
                j = b + o - order
                if 0 <= j < len(norms):
                    sums[o + window] += norms[j]
                    counts[o + window] += 1
        out[f"{name}_sum"], out[f"{name}_n"] = sums.tolist(), counts.tolist()
    return out


def episode_summary(trace: EpisodeTrace, fps: float, window: int) -> dict[str, Any]:
    """A JSON-able per-episode row (no action arrays)."""
    return {
        "index": trace.index, "mode": trace.mode, "delay": trace.delay,
        "success": trace.success, "success_step": trace.success_step, "steps": trace.steps,
        "stall_steps": trace.stall_steps, "chunks": len(trace.chunks),
        "final_distance": trace.final_distance,
        **chunk_error_sums(trace),
        "kinematics": kinematic_sums(trace, fps), "profile": boundary_profile(trace, fps, window),
    }  # fmt: skip


def chunk_error_sums(trace: EpisodeTrace) -> dict[str, float]:
    """``{<error>_sum, <error>_n}`` of each of :data:`CHUNK_ERRORS` over the chunks that
    measured it."""
    out: dict[str, float] = {}
    for name in CHUNK_ERRORS:
        values = [v for c in trace.chunks if (v := getattr(c, name)) is not None]
        out[f"{name}_sum"], out[f"{name}_n"] = float(sum(values)), len(values)
    return out


def _ratio(num: float, den: float) -> float | None:
    return num / den if den else None


def aggregate(rows: list[dict[str, Any]], fps: float) -> dict[str, Any]:
    """Pool the episode rows of one (mode, delay) into its result row."""
    n = len(rows)
    wins = [r for r in rows if r["success"]]
    low, high = wilson_interval(len(wins), n)
    result: dict[str, Any] = {
        "mode": rows[0]["mode"], "delay": rows[0]["delay"], "episodes": n,
        "successes": len(wins), "success_rate": len(wins) / n if n else math.nan,
        "ci95_low": low, "ci95_high": high,
        "mean_steps": float(np.mean([r["steps"] for r in rows])),
        "mean_stall_steps": float(np.mean([r["stall_steps"] for r in rows])),
        "steps_to_success": _mean([r["success_step"] for r in wins]),
        "time_to_success_s": _mean([r["success_step"] / fps for r in wins]),
    }  # fmt: skip
    for name in ORDERS:
        for where in ("boundary", "inside"):
            total = sum(r["kinematics"][f"{name}_{where}_sum"] for r in rows)
            count = sum(r["kinematics"][f"{name}_{where}_n"] for r in rows)
            result[f"{name}_{where}"] = _ratio(total, count)
    for name in CHUNK_ERRORS:  # rows written before a field existed count as not measured
        total = sum(r.get(f"{name}_sum", 0.0) for r in rows)
        result[name] = _ratio(total, sum(r.get(f"{name}_n", 0) for r in rows))
    result["profile"] = _pool_profile(rows)
    return result


def _pool_profile(rows: list[dict[str, Any]]) -> dict[str, list[float | None]]:
    out: dict[str, list[float | None]] = {}
    for name in PROFILED:
        sums = np.sum([r["profile"][f"{name}_sum"] for r in rows], axis=0)
        counts = np.sum([r["profile"][f"{name}_n"] for r in rows], axis=0)
        out[name] = [float(s / c) if c else None for s, c in zip(sums, counts, strict=True)]
    return out


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None
