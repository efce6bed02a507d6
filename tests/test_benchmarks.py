"""The benchmarks never run in CI; these keep their setup in step with the code they measure."""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks import bench_trainer
from tests.fixtures.latent_cache_factory import write_latent_cache


def test_trainer_benchmark_trains_the_demo_adapter_recipe_without_a_policy(
    tmp_path: Path,
) -> None:
    # the recipe gained a validate: section and L_readout, both of which need the frozen policy
    # the benchmark leaves out: its overrides must turn them off, or `make bench` fails at load
    cache = write_latent_cache(
        tmp_path / "cache", [40, 40], cameras=bench_trainer.CAMERAS, state_dim=4, action_dim=4,
        values="tiled",
    )  # fmt: skip
    figures = bench_trainer._loop(cache, tmp_path / "run", steps=2, workers=0)
    assert figures["it_s"] > 0 and 0 <= figures["data_wait"] <= 1
    rows = (tmp_path / "run" / "train.jsonl").read_text().splitlines()
    assert json.loads(rows[-1])["step"] == 2
