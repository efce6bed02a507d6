"""Every ``--seed`` of both CLIs takes a non-negative integer; anything else is refused by
argparse with one line (numpy's seed sequences refuse negatives deep inside a run)."""

from __future__ import annotations

import pytest

from frtc_data.cli.main import main as data_main
from frtc_train.cli.main import main as train_main

VERBS = [
    (data_main, ["record-sim", "--output", "x"]),
    (data_main, ["record-env", "--env", "metaworld:push-v3", "--output", "x"]),
    (train_main, ["validate", "run", "--delays", "2"]),
    (train_main, ["evaluate-policy", "policy"]),
    (train_main, ["record-rollouts", "policy", "--output", "x"]),
    (train_main, ["serve", "run", "--delay", "2"]),
]


@pytest.mark.parametrize("seed", ["-1", "1.5", "abc"])
@pytest.mark.parametrize(("main", "argv"), VERBS, ids=[v[1][0] for v in VERBS])
def test_a_bad_seed_is_refused_before_the_verb_runs(main, argv, seed, capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--seed", seed])
    assert stop.value.code == 2
    assert f"--seed: must be a non-negative integer, got '{seed}'" in capsys.readouterr().err
