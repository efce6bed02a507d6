"""The demo's claims about asynchronous execution, checked on ``results.json`` rows.

At the largest delay: ``sync`` succeeds in >= 90 % of episodes; ``naive_async`` is at least 20
points below it (the scene is sensitive to delay); ``futurertc`` is at least 15 points above
``naive_async`` and within 5 points of ``oracle``; the paper's ablation order holds in success
(``stale`` < ``scm`` < ``futurertc[no_lpolicy]`` (+OPM) < ``futurertc`` (+L_policy)); and
``futurertc`` has the lowest boundary acceleration of the deployable asynchronous modes.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

ABLATION = ("stale", "scm", "futurertc[no_lpolicy]", "futurertc")
ALTERNATIVES = ("naive_async", "stale", "vlash", "scm", "te", "rtc")  # deployable, no adapter


@dataclass(frozen=True)
class Check:
    """One claim: whether it holds and the figures behind it."""

    claim: str
    holds: bool | None  # None: the rows needed are missing
    figures: str


def check_targets(rows: Sequence[dict[str, Any]]) -> list[Check]:
    """The claims at the largest delay of ``rows`` (``results.json`` rows)."""
    if not rows:
        return []
    d = max(int(r["delay"]) for r in rows)
    at = {r["mode"]: r for r in rows if int(r["delay"]) == d}

    def pct(mode: str) -> float | None:
        row = at.get(mode)
        return None if row is None else 100.0 * float(row["success_rate"])

    def show(*modes: str) -> str:
        return ", ".join(f"{m} {_fmt(pct(m))} %" for m in modes)

    sync, naive = pct("sync"), pct("naive_async")
    ours, oracle = pct("futurertc"), pct("oracle")
    checks = [
        Check(f"sync >= 90 % at d = {d}", _cmp(sync, 90.0), show("sync")),
        Check("naive_async >= 20 points below sync", _cmp(sync, _plus(naive, 20.0)),
              show("sync", "naive_async")),
        Check("futurertc >= 15 points above naive_async", _cmp(ours, _plus(naive, 15.0)),
              show("futurertc", "naive_async")),
        Check("futurertc within 5 points of oracle", _cmp(ours, _plus(oracle, -5.0)),
              show("futurertc", "oracle")),
    ]  # fmt: skip
    order = [pct(m) for m in ABLATION]
    known_order = [v for v in order if v is not None]
    holds = None
    if len(known_order) == len(order):
        holds = all(a < b for a, b in itertools.pairwise(known_order))
    checks.append(Check("ablation: " + " < ".join(ABLATION), holds, show(*ABLATION)))
    accel = {m: at.get(m, {}).get("acceleration_boundary") for m in ("futurertc", *ALTERNATIVES)}
    known = {m: float(v) for m, v in accel.items() if v is not None}
    lowest = None if "futurertc" not in known or len(known) < 2 else (
        min(known, key=known.__getitem__) == "futurertc"
    )  # fmt: skip
    figures = ", ".join(f"{m} {v:.3g}" for m, v in sorted(known.items(), key=lambda kv: kv[1]))
    checks.append(Check("futurertc has the lowest boundary acceleration", lowest, figures))
    return checks


def format_checks(checks: Sequence[Check]) -> str:
    """One line per claim: ``[holds] claim (figures)``."""
    tag = {True: "holds  ", False: "FAILS  ", None: "missing"}
    return "\n".join(f"  [{tag[c.holds]}] {c.claim}: {c.figures}" for c in checks)


def _plus(value: float | None, delta: float) -> float | None:
    return None if value is None else value + delta


def _cmp(value: float | None, bound: float | None) -> bool | None:
    """``value >= bound`` (None when either is missing)."""
    if value is None or bound is None:
        return None
    return value >= bound - 1e-9


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.0f}"
