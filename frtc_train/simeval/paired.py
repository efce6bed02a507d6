"""Paired comparisons of two modes on the same initial states (exact McNemar test).

Every mode of one validation runs the same initial states at a delay (episode ``i`` of every
mode starts from the same scene), so two modes are compared episode by episode: only the
*discordant* episodes (one mode succeeds, the other fails) carry information about which is
better. With ``b`` episodes only mode A solves and ``c`` only mode B solves, the exact McNemar
test's two-sided p-value is ``min(1, 2 P[X <= min(b, c)])`` for ``X ~ Binomial(b + c, 1/2)``.
On shared states this is far more sensitive than comparing the two modes' separate Wilson
intervals: 84 % against 61 % over 100 states can be 31 against 8 discordant episodes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class PairedComparison:
    """Mode ``a`` against mode ``b`` at one delay, over the episodes both ran."""

    a: str
    b: str
    delay: int
    episodes: int  # initial states both modes ran
    a_only: int  # episodes a solved and b did not
    b_only: int  # episodes b solved and a did not

    @property
    def difference(self) -> float:
        """Success of ``a`` minus success of ``b``, in percentage points (0 without episodes)."""
        return 100.0 * (self.a_only - self.b_only) / self.episodes if self.episodes else 0.0

    @property
    def p_value(self) -> float:
        """Two-sided exact McNemar p-value (1 when no episode is discordant)."""
        return mcnemar_exact(self.a_only, self.b_only)

    def describe(self) -> str:
        """``+23 points on 100 shared states (31 vs 8 discordant, p = 0.0003)``."""
        return (
            f"{self.difference:+.0f} points on {self.episodes} shared states "
            f"({self.a_only} vs {self.b_only} discordant, {p_phrase(self.p_value)})"
        )


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value of ``a_only`` against ``b_only`` discordant pairs."""
    if a_only < 0 or b_only < 0:
        raise ValueError(f"discordant counts must be >= 0, got {a_only} and {b_only}")
    n = a_only + b_only
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, j) for j in range(min(a_only, b_only) + 1))
    return min(1.0, 2 * tail / 2**n)  # exact integers: 2.0**n overflows beyond 1023 pairs


def format_p(p: float) -> str:
    """Two significant digits below 0.01, two decimals above, ``< 0.0001`` below that."""
    return "< 0.0001" if p < 1e-4 else f"{p:.2g}" if p < 0.01 else f"{p:.2f}"


def p_phrase(p: float) -> str:
    """``p = 0.29`` or ``p < 0.0001``."""
    text = format_p(p)
    return f"p {text}" if text.startswith("<") else f"p = {text}"


def outcomes(episodes: Iterable[dict[str, Any]]) -> dict[tuple[str, int], dict[int, bool]]:
    """``(mode, delay) -> {episode index: success}`` from ``results.json`` episode rows."""
    table: dict[tuple[str, int], dict[int, bool]] = {}
    for e in episodes:
        table.setdefault((str(e["mode"]), int(e["delay"])), {})[int(e["index"])] = bool(
            e["success"]
        )
    return table


def compare(
    table: dict[tuple[str, int], dict[int, bool]], a: str, b: str, delay: int
) -> PairedComparison | None:
    """``a`` against ``b`` at ``delay`` on the states both ran; None if either did not run."""
    first, second = table.get((a, delay)), table.get((b, delay))
    if not first or not second:
        return None
    shared = sorted(set(first) & set(second))
    return PairedComparison(
        a, b, delay, len(shared),
        a_only=sum(first[i] and not second[i] for i in shared),
        b_only=sum(second[i] and not first[i] for i in shared),
    )  # fmt: skip
