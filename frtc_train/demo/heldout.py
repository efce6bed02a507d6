"""The demo's held-out claim: the adapter's latent is nearer the execution-time latent than the
stale one at every delay, in token MSE and through the policy's own readout.

It reads the adapter's ``eval.jsonl`` (:mod:`frtc_train.trainer.logs`): at each evaluation the
trainer writes one row per delay ``d = 1..d_max`` and one ``"all"`` row, with ``latent_mse`` /
``latent_mse_stale`` (per-token MSE against the execution-time latent) and ``readout_mse`` /
``readout_mse_stale`` (the same through the policy's readout). The claim is checked on the last
evaluation.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from frtc_train.demo.targets import Check

CLAIM = "held-out: the adapter's latent nearer the execution-time one than the stale at every delay"
PAIRS = (("latent_mse", "token MSE"), ("readout_mse", "readout MSE"))


def read_eval_log(path: Path) -> list[dict[str, Any]]:
    """The rows of an ``eval.jsonl`` (empty when the file is absent); a torn last line (the
    trainer was stopped mid-write) is skipped."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def heldout_check(rows: Sequence[dict[str, Any]]) -> Check | None:
    """The held-out claim on the last evaluation's per-delay rows (None without them)."""
    steps = [int(r["step"]) for r in rows if isinstance(r.get("delay"), int)]
    if not steps:
        return None
    last = max(steps)
    by_delay = {
        int(r["delay"]): r
        for r in rows
        if r.get("step") == last and isinstance(r.get("delay"), int)
    }
    delays = sorted(by_delay)
    figures, holds = [], True
    for key, label in PAIRS:
        if any(key not in r or f"{key}_stale" not in r for r in by_delay.values()):
            return Check(CLAIM, None, f"the evaluation at step {last} has no {key}")
        nearer = [d for d in delays if by_delay[d][key] < by_delay[d][f"{key}_stale"]]
        holds = holds and len(nearer) == len(delays)
        top = by_delay[delays[-1]]
        figures.append(
            f"{label} nearer at {len(nearer)} of {len(delays)} delays "
            f"(d={delays[-1]}: {top[key]:.3g} vs stale {top[f'{key}_stale']:.3g})"
        )
    return Check(CLAIM, holds, f"step {last}: " + "; ".join(figures))
