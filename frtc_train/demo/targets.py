"""The demo's claims about asynchronous execution, checked on ``results.json`` rows.

At the largest delay: ``sync`` succeeds in >= 90 % of episodes; ``naive_async`` is at least 20
points below it (the scene is sensitive to delay); ``futurertc`` is at least 10 points above the
best deployable alternative and within 5 points of ``oracle``; the paper's ablation order holds
in success (``stale`` < ``scm`` < ``futurertc[no_lpolicy]`` (+OPM) < ``futurertc`` (+L_policy,
L_readout)), its figures adding each step's paired time to success;
``futurertc`` has the lowest boundary acceleration and the shortest time to success of the
deployable asynchronous modes, and a shorter time to success than ``sync`` (no stalls);
``futurertc_rtc`` (the adapter's context with RTC's soft guidance toward the previous plan,
decision 57) has a lower boundary acceleration than ``futurertc`` and every alternative, with
``futurertc``'s success (at most 5 points below).

When the misalignment analysis ran (``--analysis misalignment``), the scene's regime is checked
as the paper's appendix table shows it: the stale pair executed from ``A[0:K]`` loses at least
30 points from the smallest to the largest delay; for that pair ``A[d:d+K]`` beats ``A[0:K]`` at
the largest delay; the true pair with ``A[0:K]`` stays within 5 points of delay-free execution
(``sync`` at d = 0, which the analysis runs; ``sync`` at each delay in older tables) at every
delay; and the stale observation with the true state is at least 20 points below the true pair
at the largest delay (the image, not only the state, goes stale).

A claim holds or fails on the success rates as the issue states it. Where it compares two modes
and the episodes are known, its figures add the paired comparison on the initial states both
ran (:mod:`frtc_train.simeval.paired`: the difference, the discordant episodes and the exact
McNemar p-value), which says whether the difference is more than the draw of states.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from frtc_train.simeval.paired import compare, mcnemar_exact, outcomes, p_phrase

ABLATION = ("stale", "scm", "futurertc[no_lpolicy]", "futurertc")
ALTERNATIVES = ("naive_async", "stale", "vlash", "scm", "te", "rtc")  # deployable, no adapter
GUIDED = "futurertc_rtc"  # the adapter's context + RTC's soft guidance


@dataclass(frozen=True)
class Check:
    """One claim: whether it holds and the figures behind it."""

    claim: str
    holds: bool | None  # None: the rows needed are missing
    figures: str


def check_targets(
    rows: Sequence[dict[str, Any]], episodes: Sequence[dict[str, Any]] = ()
) -> list[Check]:
    """The claims at the largest delay of ``rows`` (``results.json`` rows; its ``episodes``
    make the time-to-success comparison paired)."""
    if not rows:
        return []
    d = max(int(r["delay"]) for r in rows)
    at = {r["mode"]: r for r in rows if int(r["delay"]) == d}

    def pct(mode: str) -> float | None:
        row = at.get(mode)
        return None if row is None else 100.0 * float(row["success_rate"])

    def show(*modes: str) -> str:
        return ", ".join(f"{m} {_fmt(pct(m))} %" for m in modes)

    table = outcomes(episodes)

    def paired(a: str, b: str) -> str:
        comparison = compare(table, a, b, d)
        return "" if comparison is None else f"; paired {a} - {b}: {comparison.describe()}"

    sync, naive = pct("sync"), pct("naive_async")
    ours, oracle = pct("futurertc"), pct("oracle")
    checks = [
        Check(f"sync >= 90 % at d = {d}", _cmp(sync, 90.0), show("sync")),
        Check("naive_async >= 20 points below sync", _cmp(sync, _plus(naive, 20.0)),
              show("sync", "naive_async") + paired("sync", "naive_async")),
        Check("futurertc within 5 points of oracle", _cmp(ours, _plus(oracle, -5.0)),
              show("futurertc", "oracle") + paired("futurertc", "oracle")),
    ]  # fmt: skip
    order = [pct(m) for m in ABLATION]
    known_order = [v for v in order if v is not None]
    holds = None
    if len(known_order) == len(order):
        holds = all(a < b for a, b in itertools.pairwise(known_order))
    steps = _success_steps(episodes, d)
    ablation = "".join(paired(b, a) for a, b in itertools.pairwise(ABLATION))
    if steps and "futurertc" in at:
        ablation += _ablation_times(steps, _fps(at["futurertc"]))
    checks.append(Check("ablation: " + " < ".join(ABLATION), holds, show(*ABLATION) + ablation))
    known, figures = _boundary_ranking(at, ("futurertc", *ALTERNATIVES))
    lowest = None if "futurertc" not in known or len(known) < 2 else (
        min(known, key=known.__getitem__) == "futurertc"
    )  # fmt: skip
    checks.append(Check("futurertc has the lowest boundary acceleration", lowest, figures))
    guided = _guided_smoothest(at, pct)
    checks.append(replace(guided, figures=guided.figures + paired(GUIDED, "futurertc")))
    best, rival = _best_alternative(pct)
    if rival is not None:
        best = replace(best, figures=best.figures + paired("futurertc", rival))
    checks.append(best)
    checks.append(_fastest(at, steps))
    return checks + misalignment_checks(rows, episodes)


STALE_A0 = "stale_obs/stale_state/A[0:K]"
STALE_AD = "stale_obs/stale_state/A[d:d+K]"
STALE_OBS_TRUE_STATE = "stale_obs/true_state/A[0:K]"
TRUE_A0 = "true_obs/true_state/A[0:K]"


def _boundary_ranking(
    at: dict[str, dict[str, Any]], modes: Sequence[str]
) -> tuple[dict[str, float], str]:
    """The boundary accelerations of ``modes`` that ran, and them ranked as text (lowest first)."""
    accel = {m: at.get(m, {}).get("acceleration_boundary") for m in modes}
    known = {m: float(v) for m, v in accel.items() if v is not None}
    ranked = ", ".join(f"{m} {v:.3g}" for m, v in sorted(known.items(), key=lambda kv: kv[1]))
    return known, ranked


def _guided_smoothest(at: dict[str, dict[str, Any]], pct: Any) -> Check:
    """``futurertc_rtc``: a lower boundary acceleration than ``futurertc`` and every
    alternative that ran, at most 5 points below ``futurertc`` in success."""
    claim = f"{GUIDED} has the lowest boundary acceleration, with futurertc's success"
    known, ranked = _boundary_ranking(at, (GUIDED, "futurertc", *ALTERNATIVES))
    ours, base = pct(GUIDED), pct("futurertc")
    if GUIDED not in known or "futurertc" not in known or ours is None or base is None:
        return Check(claim, None, "")
    smoothest = min(known, key=known.__getitem__) == GUIDED
    figures = f"{ranked}; success {GUIDED} {_fmt(ours)} %, futurertc {_fmt(base)} %"
    return Check(claim, smoothest and bool(_cmp(ours, base - 5.0)), figures)


def _best_alternative(pct: Any) -> tuple[Check, str | None]:
    """``futurertc`` at least 10 points above every deployable alternative that ran; and the
    best of those alternatives (None when none ran)."""
    ours = pct("futurertc")
    others = {m: pct(m) for m in ALTERNATIVES if pct(m) is not None}
    if ours is None or not others:
        return Check("futurertc >= 10 points above the best alternative", None, ""), None
    best = max(others, key=others.__getitem__)
    return Check(
        "futurertc >= 10 points above the best alternative", _cmp(ours, others[best] + 10.0),
        f"futurertc {_fmt(ours)} %, best alternative {best} {_fmt(others[best])} %",
    ), best  # fmt: skip


def _fastest(at: dict[str, dict[str, Any]], steps: dict[str, dict[int, int]]) -> Check:
    """``futurertc`` reaches the goal sooner than the deployable alternatives and ``sync``.

    With the episodes (``steps``), each comparison is paired: the mean time to success over the
    initial states both modes solved (a mode that solves only the easy states is not faster
    for it), with the exact sign test on the states where one of the two was sooner; without
    them, the rows' means.
    """
    claim = "futurertc has the shortest time to success (alternatives and sync)"
    others = [m for m in ("sync", *ALTERNATIVES) if m in at]
    figures, holds = [], True
    for mode in others:
        pair = _paired_times(steps, "futurertc", mode, _fps(at["futurertc"])) if steps else None
        if pair is not None:
            ours, theirs, note = pair
        else:
            ours_row, theirs_row, note = _time(at.get("futurertc")), _time(at[mode]), ""
            if steps or ours_row is None or theirs_row is None:
                continue
            ours, theirs = ours_row, theirs_row
        holds = holds and ours < theirs
        figures.append(f"{mode} {theirs:.2f} s vs {ours:.2f} s{note}")
    if not figures:
        return Check(claim, None, "")
    return Check(claim, holds, "; ".join(figures))


def _success_steps(episodes: Sequence[dict[str, Any]], d: int) -> dict[str, dict[int, int]]:
    """Mode -> initial state -> control steps to success, over the successes at delay ``d``."""
    steps: dict[str, dict[int, int]] = {}
    for e in episodes:
        if int(e["delay"]) == d and e.get("success") and e.get("success_step") is not None:
            steps.setdefault(e["mode"], {})[int(e["index"])] = int(e["success_step"])
    return steps


def _paired_times(
    steps: dict[str, dict[int, int]], a: str, b: str, fps: float
) -> tuple[float, float, str] | None:
    """Mean seconds to success of ``a`` and ``b`` on the states both solved, and a note with
    the sign test (None when they share no solved state)."""
    both = sorted(set(steps.get(a, {})) & set(steps.get(b, {})))
    if not both:
        return None
    ours = sum(steps[a][i] for i in both) / len(both) / fps
    theirs = sum(steps[b][i] for i in both) / len(both) / fps
    sooner = sum(steps[a][i] < steps[b][i] for i in both)
    later = sum(steps[a][i] > steps[b][i] for i in both)
    sign_test = p_phrase(mcnemar_exact(sooner, later))  # the exact sign test; ties carry nothing
    note = f" on {len(both)} shared ({a} sooner on {sooner}, later on {later}, sign test "
    return ours, theirs, note + sign_test + ")"


def _ablation_times(steps: dict[str, dict[int, int]], fps: float) -> str:
    """Each ablation step's paired time to success (figures only: the order is in success)."""
    parts = []
    for a, b in itertools.pairwise(ABLATION):
        pair = _paired_times(steps, b, a, fps)
        if pair is not None:
            parts.append(f"{b} {pair[0]:.2f} s vs {a} {pair[1]:.2f} s{pair[2]}")
    return "; time to success: " + "; ".join(parts) if parts else ""


def _time(row: dict[str, Any] | None) -> float | None:
    value = None if row is None else row.get("time_to_success_s")
    return None if value is None or value != value else float(value)  # None or NaN: none


def _fps(row: dict[str, Any]) -> float:
    """Control rate of a row (steps to success over time to success; 30 Hz by default)."""
    steps, seconds = row.get("steps_to_success"), _time(row)
    return float(steps) / seconds if steps and seconds else 30.0


def misalignment_checks(
    rows: Sequence[dict[str, Any]], episodes: Sequence[dict[str, Any]] = ()
) -> list[Check]:
    """The scene's regime from the misalignment rows (empty when the analysis did not run);
    with the analysis' episodes the comparisons between rows are paired as well."""
    table: dict[str, dict[int, float]] = {}
    for r in rows:
        table.setdefault(r["mode"], {})[int(r["delay"])] = 100.0 * float(r["success_rate"])
    if STALE_A0 not in table:
        return []
    delays = sorted(table[STALE_A0])
    lo, hi = delays[0], delays[-1]

    def at(mode: str, d: int) -> float | None:
        return table.get(mode, {}).get(d)

    def show(mode: str, *ds: int) -> str:
        return ", ".join(f"{mode} d={d} {_fmt(at(mode, d))} %" for d in ds)

    outcome = outcomes(episodes)

    def paired(a: str, b: str, d: int) -> str:
        comparison = compare(outcome, a, b, d)
        return "" if comparison is None else f"; paired: {comparison.describe()}"

    free = at("sync", 0)  # delay-free execution; older tables: sync at each delay (stalls)

    def reference(d: int) -> float | None:
        return free if free is not None else at("sync", d)

    sync_gap = [
        abs(at(TRUE_A0, d) - reference(d))  # type: ignore[operator]
        for d in delays
        if at(TRUE_A0, d) is not None and reference(d) is not None
    ]
    against = "delay-free sync (d=0)" if free is not None else "sync"
    return [
        Check(f"regime: the stale pair with A[0:K] falls >= 30 points from d={lo} to d={hi}",
              _cmp(at(STALE_A0, lo), _plus(at(STALE_A0, hi), 30.0)), show(STALE_A0, lo, hi)),
        Check(f"regime: for the stale pair A[d:d+K] beats A[0:K] at d={hi}",
              None if at(STALE_AD, hi) is None else at(STALE_AD, hi) > at(STALE_A0, hi),  # type: ignore[operator]
              f"{show(STALE_AD, hi)}, {show(STALE_A0, hi)}{paired(STALE_AD, STALE_A0, hi)}"),
        Check(f"regime: the true pair with A[0:K] within 5 points of {against} at every delay",
              None if len(sync_gap) < len(delays) else max(sync_gap) <= 5.0 + 1e-9,
              "largest gap " + (f"{max(sync_gap):.0f} points" if sync_gap else "–")
              + ("" if free is None else f" (delay-free sync {_fmt(free)} %)")),
        Check(f"regime: stale observation + true state >= 20 points below the true pair at d={hi}",
              _cmp(at(TRUE_A0, hi), _plus(at(STALE_OBS_TRUE_STATE, hi), 20.0)),
              f"{show(STALE_OBS_TRUE_STATE, hi)}, {show(TRUE_A0, hi)}"
              f"{paired(TRUE_A0, STALE_OBS_TRUE_STATE, hi)}"),
    ]  # fmt: skip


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
