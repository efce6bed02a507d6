"""The whole chain a user runs: LeRobot dataset -> cache-latents (pixels) -> frtc-train debug."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_data.cli.main import main as frtc_data
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.cli.main import main as frtc_train
from tests.fixtures.dataset_factory import make_lerobot_dataset

DEBUG = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"


@pytest.mark.integration
def test_debug_recipe_on_a_real_latent_cache(tmp_path: Path) -> None:
    dataset = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(12, 9, 10),
                                   cameras={"front": (32, 32), "wrist": (32, 32)})  # fmt: skip
    cache = tmp_path / "cache"
    assert frtc_data(["cache-latents", str(dataset), "--encoder", "pixels", "--output",
                      str(cache), "--no-progress"]) == 0  # fmt: skip
    out = tmp_path / "run"
    # the factory's actions (3-D) are no state dims: a delta roll-forward over dims 0..2
    args = [
        str(DEBUG),
        f"data.cache={cache}",
        f"output_dir={out}",
        "adapter.rollforward.mode=delta",
    ]
    assert frtc_train([*args, "train.steps=2"]) == 0
    assert frtc_train(args) == 0
    steps = [json.loads(line)["step"] for line in (out / "train.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]
    adapter = FutureRTCAdapter.from_pretrained(out / "model")
    assert adapter.config.camera_keys == ["observation.images.front", "observation.images.wrist"]
    assert [c.grid for c in adapter.config.cameras] == [[8, 8], [8, 8]]
    evaluated = [json.loads(line) for line in (out / "eval.jsonl").read_text().splitlines()]
    assert evaluated[-1]["delay"] == "all" and evaluated[-1]["step"] == 4
