"""The gap analysis: how much of ``futurertc``'s gap to ``oracle`` each revealed input closes.

Each ``futurertc/...`` mode (:func:`frtc_train.simeval.modes.gap_modes`) runs the adapter
with one of its predictions replaced by the oracle's true input. Against ``futurertc`` on the
same initial states it has a success difference (exact McNemar) and a time to success; the
time is compared on the states that ``futurertc``, ``oracle`` and the mode all solve, so
that ``closed = (t_futurertc - t_mode) / (t_futurertc - t_oracle)`` is the share of the time
gap that knowing that input removes (1: as fast as the oracle; 0: no faster than the
adapter), with the exact sign test of the mode against ``futurertc`` on the states both solve.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from frtc_train.simeval.modes import GAP_PREFIX
from frtc_train.simeval.paired import compare, format_p, mcnemar_exact, outcomes

REFERENCE, TARGET = "futurertc", "oracle"


@dataclass(frozen=True)
class GapRow:
    """One mode of the gap analysis at one delay (times in seconds; None: nothing shared)."""

    mode: str
    delay: int
    success_rate: float
    minus_futurertc: float  # success points against futurertc on the shared states
    success_p: float  # exact McNemar against futurertc
    shared_solved: int  # states futurertc, oracle and this mode all solve
    time_s: float | None  # this mode's mean time to success on them
    futurertc_time_s: float | None
    oracle_time_s: float | None
    closed: float | None  # share of futurertc's time gap to oracle this mode closes
    sooner: int  # states both this mode and futurertc solve where this mode is sooner
    later: int
    time_p: float  # exact sign test of sooner against later


def gap_rows(episodes: list[dict[str, Any]], fps: float) -> list[GapRow]:
    """The gap analysis at the largest delay where ``futurertc`` and a gap mode ran (empty
    when none did); rows in run order, ``futurertc`` first and ``oracle`` last."""
    steps: dict[str, dict[int, int]] = {}
    delays = {int(e["delay"]) for e in episodes if str(e["mode"]).startswith(GAP_PREFIX)}
    if not delays:
        return []
    d = max(delays)
    modes = list(dict.fromkeys(str(e["mode"]) for e in episodes if int(e["delay"]) == d))
    if REFERENCE not in modes:
        return []
    for e in episodes:
        if int(e["delay"]) == d and e.get("success") and e.get("success_step") is not None:
            steps.setdefault(str(e["mode"]), {})[int(e["index"])] = int(e["success_step"])
    table = outcomes(episodes)
    order = [REFERENCE, *(m for m in modes if m.startswith(GAP_PREFIX))]
    order += [TARGET] if TARGET in modes else []
    return [_row(m, d, table, steps, fps) for m in order]


def _row(
    mode: str, d: int, table: dict[tuple[str, int], dict[int, bool]],
    steps: dict[str, dict[int, int]], fps: float,
) -> GapRow:  # fmt: skip
    paired = compare(table, mode, REFERENCE, d)
    ran = table.get((mode, d), {})
    ours, ref, target = steps.get(mode, {}), steps.get(REFERENCE, {}), steps.get(TARGET, {})
    # the states all three solve (an oracle that ran and solved none leaves none; without an
    # oracle, the states the row and futurertc solve)
    ran_target = (TARGET, d) in table
    shared = sorted(set(ours) & set(ref) & (set(target) if ran_target else set(ref)))

    def mean(solved: dict[int, int]) -> float | None:
        return sum(solved[i] for i in shared) / len(shared) / fps if shared and solved else None

    t, t_ref, t_target = mean(ours), mean(ref), mean(target)
    closed = None
    if t is not None and t_ref is not None and t_target is not None and t_ref > t_target:
        closed = (t_ref - t) / (t_ref - t_target)
    both = set(ours) & set(ref)
    sooner = sum(ours[i] < ref[i] for i in both)
    later = sum(ours[i] > ref[i] for i in both)
    return GapRow(
        mode, d, success_rate=sum(ran.values()) / len(ran) if ran else float("nan"),
        minus_futurertc=paired.difference if paired else 0.0,
        success_p=paired.p_value if paired else 1.0, shared_solved=len(shared), time_s=t,
        futurertc_time_s=t_ref, oracle_time_s=t_target, closed=closed, sooner=sooner,
        later=later, time_p=mcnemar_exact(sooner, later),
    )  # fmt: skip


def _results_rows(results: dict[str, Any]) -> list[GapRow]:
    """:func:`gap_rows` of a validation's ``results`` (its episode rows and control rate)."""
    return gap_rows(results.get("episodes", []), float(results.get("fps") or 30.0))


def gap_summary(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The gap rows of a validation's results as JSON-ready dicts (empty without the analysis)."""
    return [asdict(r) for r in _results_rows(results)]


def gap_markdown(results: dict[str, Any]) -> list[str]:
    """The gap table for ``results.md`` (no lines without the analysis)."""
    rows = _results_rows(results)
    if len(rows) < 2:
        return []
    n = rows[0].shared_solved
    out = [
        "",
        f"## Where `futurertc`'s gap to `oracle` comes from at d = {rows[0].delay}",
        "",
        "Each `futurertc/...` row replaces some of the adapter's predictions with the oracle's "
        "true inputs; `matched_noise` gives the true latents plus isotropic noise of the "
        "prediction's own error size. Time to success is the mean on the states `futurertc`, "
        f"`oracle` and the row all solve ({n} for `futurertc`); *closed* is the share of "
        "`futurertc`'s time gap to `oracle` that the row removes.",
        "",
        "| mode | success % | minus futurertc (p) | time to success (s): row / futurertc / "
        "oracle (states) | closed | sooner / later than futurertc (p) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        versus = (
            "–" if r.mode == REFERENCE else f"{r.minus_futurertc:+.0f} ({format_p(r.success_p)})"
        )
        timing = "–" if r.mode == REFERENCE else f"{r.sooner} / {r.later} ({format_p(r.time_p)})"
        closed = "–" if r.closed is None or r.mode == REFERENCE else f"{100 * r.closed:.0f} %"
        seconds = (
            "–"
            if r.time_s is None
            else f"{r.time_s:.2f} / {_s(r.futurertc_time_s)} / "
            f"{_s(r.oracle_time_s)} ({r.shared_solved})"
        )
        out.append(
            f"| {r.mode} | {100 * r.success_rate:.0f} | {versus} | {seconds} | {closed} "
            f"| {timing} |"
        )
    return out


def _s(seconds: float | None) -> str:
    return "–" if seconds is None else f"{seconds:.2f}"
