"""Benchmark the trainer's data-wait share (target <= 10 % of step time).

A synthetic latent cache at the demo scene's shapes (2 cameras x 8 x 8 x 64 float16, 4-D
state and action, episodes of 120 frames; ``tests/fixtures/latent_cache_factory.py``) feeds the
``recipes/demo_adapter.yaml`` adapter (batch 64, d_max 8, chunk 16; no frozen policy, so
L_policy, L_readout and the recipe's validate: section are off, which makes steps cheaper and
the data share larger than in a real run). Figures, all in this process:

- ``data_wait_inline`` / ``data_wait_workers``: the share of wall time the loop spent waiting
  for the next batch, from the trainer's own log (second half of the run), with batches drawn
  in the training process and by one DataLoader worker.
- ``loop_vs_compute``: steps/s of the full loop (data, step, logging) over steps/s of bare
  optimisation steps on one pre-drawn batch (the ceiling).
"""

from __future__ import annotations

import importlib.util
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from benchmarks.run import is_quick
from frtc_train.recipe import load_recipe
from frtc_train.trainer.loop import Trainer, train_step
from frtc_train.trainer.task import to_device

ROOT = Path(__file__).resolve().parents[1]
CAMERAS = {
    "observation.images.scene": ((8, 8), 64, "float16"),
    "observation.images.wrist": ((8, 8), 64, "float16"),
}


def _factory() -> Any:
    """``tests/fixtures/latent_cache_factory.py`` loaded from its file."""
    path = ROOT / "tests" / "fixtures" / "latent_cache_factory.py"
    spec = importlib.util.spec_from_file_location("frtc_latent_cache_factory", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _overrides(cache: Path, out: Path, steps: int, workers: int) -> list[str]:
    return [
        f"data.cache={cache}", f"output_dir={out}", f"train.steps={steps}",
        f"train.log_every={steps // 2}", f"train.checkpoint_every={steps}", "train.eval_every=0",
        f"train.num_workers={workers}", "train.progress=false", "loss.policy=0", "loss.readout=0",
        "policy.backend=null", "policy.checkpoint=null", "data.eval_episodes=1", "device=cpu",
        "validate.enabled=false",  # the recipe's validate: section needs the frozen policy
    ]  # fmt: skip


def _loop(cache: Path, out: Path, steps: int, workers: int) -> dict[str, float]:
    """Train through the real trainer; the last log row covers the second half."""
    recipe = load_recipe(
        ROOT / "recipes" / "demo_adapter.yaml", _overrides(cache, out, steps, workers)
    )
    trainer = Trainer(recipe)
    try:
        trainer.setup()
        trainer.train()
    finally:
        trainer.cleanup()
    last = json.loads((out / "train.jsonl").read_text().splitlines()[-1])
    return {"it_s": last["it_s"], "data_wait": last["data_wait"]}


def _compute_only(cache: Path, out: Path, steps: int) -> float:
    """Steps/s of bare optimisation steps on one batch (same model and optimiser)."""
    recipe = load_recipe(ROOT / "recipes" / "demo_adapter.yaml", _overrides(cache, out, steps, 0))
    trainer = Trainer(recipe)
    try:
        trainer.setup()
        assert trainer.task is not None
        batch = to_device(next(iter(trainer.task.batches(0))), trainer.device)
        run = lambda n: train_step(  # noqa: E731
            trainer.forward, trainer.task, batch, n, trainer.optimizer, grad_clip=1.0,
            autocast=trainer._autocast(),
        )  # fmt: skip
        for n in range(3):
            run(n)
        start = time.perf_counter()
        for n in range(steps // 2):
            run(n)
        return (steps // 2) / (time.perf_counter() - start)
    finally:
        trainer.cleanup()


def main() -> dict[str, Any]:
    """Run the benchmark; print and return the figures."""
    steps = 20 if is_quick() else 60
    episodes = 10 if is_quick() else 40
    with tempfile.TemporaryDirectory(prefix="frtc-bench-trainer-") as tmp:
        root = Path(tmp)
        cache = _factory().write_latent_cache(
            root / "cache", [120] * episodes, cameras=CAMERAS, state_dim=4, action_dim=4,
            values="tiled",
        )  # fmt: skip
        torch.manual_seed(0)
        torch.set_num_threads(1)  # a shared 2-core machine: one compute thread, one loader
        inline = _loop(cache, root / "inline", steps, 0)
        workers = _loop(cache, root / "workers", steps, 1)
        ceiling = _compute_only(cache, root / "compute", steps)
    result = {
        "steps": steps,
        "batch": 64,
        "data_wait_inline": inline["data_wait"],
        "data_wait_workers": workers["data_wait"],
        "it_s_inline": inline["it_s"],
        "it_s_workers": workers["it_s"],
        "it_s_compute_only": ceiling,
        "loop_vs_compute": max(inline["it_s"], workers["it_s"]) / ceiling,
        "target_data_wait": 0.10,
    }
    print(f"trainer: data wait {100 * inline['data_wait']:.1f} % inline, "
          f"{100 * workers['data_wait']:.1f} % with 1 worker (target <= 10 %); "
          f"{inline['it_s']:.1f} / {workers['it_s']:.1f} it/s vs {ceiling:.1f} it/s "
          f"compute-only ({100 * result['loop_vs_compute']:.0f} %)")  # fmt: skip
    return result


if __name__ == "__main__":
    main()
