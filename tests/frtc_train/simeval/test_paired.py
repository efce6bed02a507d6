"""Paired comparisons of modes on shared initial states (exact McNemar)."""

from __future__ import annotations

import pytest
from scipy.stats import binomtest

from frtc_train.simeval.paired import compare, format_p, mcnemar_exact, outcomes
from frtc_train.simeval.report import markdown


@pytest.mark.parametrize(("a", "b"), [(31, 8), (5, 13), (12, 8), (0, 7), (40, 0), (3, 3)])
def test_mcnemar_exact_is_the_two_sided_binomial_test_on_discordant_pairs(a: int, b: int) -> None:
    expected = binomtest(a, a + b, 0.5, alternative="two-sided").pvalue
    assert mcnemar_exact(a, b) == pytest.approx(expected, rel=1e-9)
    assert mcnemar_exact(b, a) == pytest.approx(expected, rel=1e-9)


def test_mcnemar_exact_edge_cases() -> None:
    assert mcnemar_exact(0, 0) == 1.0  # no discordant state: no evidence either way
    assert mcnemar_exact(5, 0) == pytest.approx(2 / 32)
    with pytest.raises(ValueError, match="discordant counts"):
        mcnemar_exact(-1, 2)


@pytest.mark.parametrize(("a", "b"), [(600, 500), (1100, 1000), (2500, 2400), (3000, 0)])
def test_mcnemar_exact_holds_for_more_than_1023_discordant_states(a: int, b: int) -> None:
    """2.0 ** n overflows a float at n = 1024 (e.g. the gap table's sign test on 2000 states)."""
    expected = binomtest(a, a + b, 0.5, alternative="two-sided").pvalue
    assert mcnemar_exact(a, b) == pytest.approx(expected, rel=1e-6, abs=1e-300)


def _episode(mode: str, index: int, success: bool, delay: int = 8) -> dict[str, object]:
    return {"mode": mode, "delay": delay, "index": index, "success": success}


def test_compare_counts_discordant_states_among_those_both_modes_ran() -> None:
    a = [True, True, False, True, False, True]
    b = [True, False, False, False, True]  # b ran one state fewer
    rows = [_episode("futurertc", i, s) for i, s in enumerate(a)]
    rows += [_episode("stale", i, s) for i, s in enumerate(b)]
    rows += [_episode("stale", 0, False, delay=2)]  # another delay: not paired with d = 8
    comparison = compare(outcomes(rows), "futurertc", "stale", 8)
    assert comparison is not None
    assert (comparison.episodes, comparison.a_only, comparison.b_only) == (5, 2, 1)
    assert comparison.difference == pytest.approx(20.0)
    assert comparison.describe() == "+20 points on 5 shared states (2 vs 1 discordant, p = 1.00)"
    assert compare(outcomes(rows), "futurertc", "oracle", 8) is None  # oracle did not run


def test_format_p() -> None:
    assert format_p(0.5) == "0.50"
    assert format_p(0.00029) == "0.00029"
    assert format_p(3e-7) == "< 0.0001"


def _row(mode: str, rate: float) -> dict[str, object]:
    return {
        "mode": mode, "delay": 8, "episodes": 4, "success_rate": rate, "ci95_low": 0.0,
        "ci95_high": 1.0, "steps_to_success": None, "time_to_success_s": None,
        "latent_error": None, "state_error": None,
        **{f"{n}_{w}": None for n in ("velocity", "acceleration", "jerk")
           for w in ("boundary", "inside")},
    }  # fmt: skip


def test_results_markdown_pairs_every_mode_with_futurertc() -> None:
    wins = {"futurertc": [1, 1, 1, 0], "stale": [0, 0, 1, 0], "oracle": [1, 1, 1, 1]}
    results = {
        "settings": {"episodes": 4, "execute": 8, "seed": 1, "policy_backend": "demo",
                     "policy_dir": "p", "adapter_dir": "a"},
        "rows": [_row(m, sum(w) / 4) for m, w in wins.items()],
        "episodes": [_episode(m, i, bool(s)) for m, w in wins.items() for i, s in enumerate(w)],
    }  # fmt: skip
    text = markdown(results)
    assert "## Paired against `futurertc` at d = 8" in text
    assert "| stale | -50 | 4 | 0 | 2 | 0.50 |" in text
    assert "| oracle | +25 | 4 | 1 | 0 | 1.00 |" in text
    del results["episodes"]  # an older results.json: no paired section, no error
    assert "Paired" not in markdown(results)
