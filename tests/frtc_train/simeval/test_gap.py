"""The gap analysis' figures: success against futurertc, time on shared states, share closed."""

from __future__ import annotations

import pytest

from frtc_train.simeval.gap import gap_markdown, gap_rows, gap_summary


def _ep(mode: str, index: int, step: int | None, delay: int = 8) -> dict[str, object]:
    return {"mode": mode, "delay": delay, "index": index, "success": step is not None,
            "success_step": step}  # fmt: skip


def _episodes() -> list[dict[str, object]]:
    """Four states: futurertc 100 steps, oracle 60, the wrist reveal 80, the state reveal 100;
    state 3 only oracle and the wrist reveal solve; the wrist reveal fails state 2."""
    rows = []
    for i in range(4):
        rows.append(_ep("futurertc", i, 100 if i < 3 else None))
        rows.append(_ep("futurertc/true_state", i, 100 if i < 3 else None))
        rows.append(_ep("futurertc/true_wrist", i, 80 if i != 2 else None))
        rows.append(_ep("oracle", i, 60))
    return rows


def test_the_share_closed_is_taken_on_the_states_all_three_solve() -> None:
    rows = {r.mode: r for r in gap_rows(_episodes(), fps=20.0)}
    assert list(rows) == ["futurertc", "futurertc/true_state", "futurertc/true_wrist", "oracle"]
    wrist = rows["futurertc/true_wrist"]
    assert wrist.shared_solved == 2  # states 0 and 1
    assert (wrist.time_s, wrist.futurertc_time_s, wrist.oracle_time_s) == (4.0, 5.0, 3.0)
    assert wrist.closed == pytest.approx(0.5)
    assert (wrist.sooner, wrist.later) == (2, 0)
    assert wrist.success_rate == 0.75 and wrist.minus_futurertc == 0.0  # one more, one less
    assert rows["futurertc/true_state"].closed == pytest.approx(0.0)
    assert rows["oracle"].closed == pytest.approx(1.0)


def test_nothing_without_gap_modes_and_the_table_otherwise() -> None:
    plain = [e for e in _episodes() if not str(e["mode"]).startswith("futurertc/")]
    assert gap_rows(plain, fps=20.0) == []
    assert gap_markdown({"episodes": plain, "fps": 20.0}) == []
    results = {"episodes": _episodes(), "fps": 20.0}
    text = "\n".join(gap_markdown(results))
    assert "| futurertc/true_wrist | 75 | +0 (1.00) | 4.00 / 5.00 / 3.00 (2) | 50 % |" in text
    assert [g["mode"] for g in gap_summary(results)][-1] == "oracle"


def test_the_largest_delay_with_a_gap_mode_is_the_one_reported() -> None:
    episodes = [*_episodes(), _ep("futurertc", 0, 50, delay=2), _ep("oracle", 0, 40, delay=2)]
    assert {r.delay for r in gap_rows(episodes, fps=20.0)} == {8}


def test_an_oracle_that_solves_nothing_leaves_no_state_to_time() -> None:
    """The times are on the states futurertc, oracle and the row all solve: none here, not the
    states futurertc and the row solve."""
    episodes = [e for e in _episodes() if e["mode"] != "oracle"]
    episodes += [_ep("oracle", i, None) for i in range(4)]
    rows = {r.mode: r for r in gap_rows(episodes, fps=20.0)}
    wrist = rows["futurertc/true_wrist"]
    assert wrist.shared_solved == 0 and wrist.time_s is None and wrist.closed is None
    assert (wrist.sooner, wrist.later) == (2, 0)  # on the states it and futurertc solve
    text = "\n".join(gap_markdown({"episodes": episodes, "fps": 20.0}))
    assert "| futurertc/true_wrist | 75 | +0 (1.00) | – | – |" in text
    # without an oracle the times are on the states the row and futurertc solve
    alone = {r.mode: r for r in gap_rows([e for e in episodes if e["mode"] != "oracle"], 20.0)}
    assert alone["futurertc/true_wrist"].shared_solved == 2
