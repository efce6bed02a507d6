"""The demo's held-out claim, read from the adapter trainer's eval log."""

from __future__ import annotations

import json
from pathlib import Path

from frtc_train.demo.heldout import heldout_check, read_eval_log


def _row(step: int, delay: int | str, latent: float, stale: float, readout: float) -> dict:
    return {
        "step": step, "delay": delay, "n": 8, "latent_mse": latent, "latent_mse_stale": stale,
        "readout_mse": readout, "readout_mse_stale": 0.01,
    }  # fmt: skip


def test_the_claim_holds_only_when_every_delay_is_nearer_in_both_measures() -> None:
    early = [_row(500, d, 0.5, 0.4, 0.02) for d in (1, 2)]  # worse than stale: not the last step
    last = [_row(1500, 1, 0.1, 0.2, 0.002), _row(1500, 2, 0.3, 0.6, 0.005)]
    check = heldout_check([*early, *last, _row(1500, "all", 0.2, 0.4, 0.003)])
    assert check is not None and check.holds is True
    assert "step 1500" in check.figures and "token MSE nearer at 2 of 2 delays" in check.figures
    # the readout is what the policy reads: a latent nearer in MSE but not there fails
    last[1]["readout_mse"] = 0.02
    check = heldout_check(last)
    assert check is not None and check.holds is False
    assert "readout MSE nearer at 1 of 2 delays (d=2: 0.02 vs stale 0.01)" in check.figures


def test_a_log_without_readout_is_missing_and_no_log_is_no_claim(tmp_path: Path) -> None:
    rows = [{"step": 10, "delay": 1, "latent_mse": 0.1, "latent_mse_stale": 0.2}]
    check = heldout_check(rows)
    assert check is not None and check.holds is None and "no readout_mse" in check.figures
    assert heldout_check([]) is None
    assert read_eval_log(tmp_path / "absent.jsonl") == []


def test_a_torn_last_line_is_skipped(tmp_path: Path) -> None:
    log = tmp_path / "eval.jsonl"
    log.write_text(json.dumps(_row(5, 1, 0.1, 0.2, 0.001)) + "\n" + '{"step": 6, "del')
    assert [r["step"] for r in read_eval_log(log)] == [5]
