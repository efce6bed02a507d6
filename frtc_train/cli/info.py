"""``frtc-train info RECIPE.yaml``: parameter count and measured forward latency."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path
from typing import Any

from frtc_data.cache.format import LatentCache
from frtc_train.adapter import AdapterConfig, adapter_summary, count_parameters
from frtc_train.adapter.options import AdapterTaskOptions
from frtc_train.recipe import Recipe, load_recipe

HELP = "print a recipe's model size and measured forward latency"
EXAMPLE = "frtc-train info recipes/smolvla_adapter.yaml data.cache=outputs/cache --device cuda"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """RECIPE, overrides, --batch, --device, --repeats."""
    parser.add_argument("recipe", help="recipe YAML")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="dotted overrides")
    parser.add_argument("--batch", type=int, default=1, help="batch of the timed forward pass")
    parser.add_argument("--device", default="cpu", help="device of the timed forward pass")
    parser.add_argument("--repeats", type=int, default=10, help="timed repetitions (median)")


def adapter_config(options: AdapterTaskOptions) -> AdapterConfig:
    """The adapter config a recipe trains (shapes from the cache manifest)."""
    cache = LatentCache(Path(options.data.cache).expanduser(), require_complete=False)
    model = asdict(options.adapter)
    rollforward = model.pop("rollforward")
    return AdapterConfig.for_cache(
        cache, d_max=options.data.d_max, rollforward=rollforward,
        cameras=options.data.cameras, **model,
    )  # fmt: skip


def describe(recipe: Recipe, *, batch: int, device: str, repeats: int) -> dict[str, Any]:
    """Summary figures of the recipe's model (kind adapter: :func:`adapter_summary`)."""
    if recipe.kind == "adapter":
        config = adapter_config(recipe.task)
        summary = adapter_summary(config, batch=batch, repeats=repeats, device=device)
        cams = ", ".join(f"{c.key} {c.grid[0]}x{c.grid[1]}x{c.dim}" for c in config.cameras)
        shape = f"cameras [{cams}], state {config.state_dim}, action {config.action_dim}"
        return {**summary, "shape": f"{shape}, d_max {config.d_max}"}
    from frtc_train.trainer.distributed import DistInfo, resolve_device
    from frtc_train.trainer.task import TaskContext, build_task

    context = TaskContext(device=resolve_device(device, DistInfo()), rank=0, world_size=1,
                          seed=recipe.seed, batch_size=recipe.train.batch_size, num_workers=0,
                          output_dir=Path(recipe.output_dir))  # fmt: skip
    task = build_task(recipe.kind, recipe.task, context)
    try:
        return {"params": count_parameters(task.model), "device": device}
    finally:
        task.close()


def run(args: argparse.Namespace) -> int:
    """Print the summary."""
    recipe = load_recipe(args.recipe, args.overrides)
    info = describe(recipe, batch=args.batch, device=args.device, repeats=args.repeats)
    print(f"recipe      {args.recipe} (kind {recipe.kind})")
    if "shape" in info:
        print(f"shape       {info['shape']}")
    print(f"parameters  {info['params']:,} ({info['params'] / 1e6:.2f} M)")
    if "params_scm" in info:
        print(f"  SCM       {info['params_scm']:,}")
        print(f"  OPM       {info['params_opm']:,}")
    if "latency_ms" in info:
        print(f"latency     {info['latency_ms']:.2f} ms per forward (batch {info['batch']}, "
              f"{info['device']}, median of {args.repeats})")  # fmt: skip
    return 0
