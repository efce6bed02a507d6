"""``frtc-train info RECIPE.yaml``: parameter count and measured forward latency."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path
from typing import Any

from frtc_data.cache.format import LatentCache
from frtc_train.adapter import AdapterConfig, adapter_summary, count_parameters
from frtc_train.adapter.action_space import check_rollforward
from frtc_train.adapter.options import AdapterTaskOptions
from frtc_train.adapter.task import camera_key
from frtc_train.recipe import Recipe, load_recipe

HELP = "print a recipe's model size and measured forward latency"
EXAMPLE = "frtc-train info recipes/smolvla_adapter.yaml data.cache=outputs/cache --device cuda"


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (``--batch 0`` is refused by the parser, in one line)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """RECIPE, overrides, --batch, --device, --repeats (flags also among the overrides)."""
    parser.add_argument("recipe", help="recipe YAML")
    parser.add_argument(  # REMAINDER: argparse cannot gather positionals a flag interrupts
        "overrides", nargs=argparse.REMAINDER, metavar="key=value",
        help="dotted overrides; the flags may come among them",
    )  # fmt: skip
    add_flags(parser)


def add_flags(parser: argparse.ArgumentParser) -> None:
    """--batch, --device, --repeats."""
    parser.add_argument(
        "--batch", type=positive_int, default=1, help="batch of the timed forward pass"
    )
    parser.add_argument("--device", default="cpu", help="device of the timed forward pass")
    parser.add_argument(
        "--repeats", type=positive_int, default=10, help="timed repetitions (median)"
    )


def split_flags(args: argparse.Namespace) -> argparse.Namespace:
    """Read the flags that came after the first override (``RECIPE k=v --device cuda k=w``)
    out of ``args.overrides``; an unknown flag ends with argparse's one-line error."""
    if not any(a.startswith("-") for a in args.overrides):
        return args
    parser = argparse.ArgumentParser(prog="frtc-train info", add_help=False)
    add_flags(parser)
    parser.add_argument("overrides", nargs="*")
    parser.set_defaults(batch=args.batch, device=args.device, repeats=args.repeats)
    rest = parser.parse_intermixed_args(args.overrides)
    return argparse.Namespace(**{**vars(args), **vars(rest)})


def adapter_config(options: AdapterTaskOptions) -> AdapterConfig:
    """The adapter config a recipe trains (shapes from the cache manifest); camera short
    names and the roll-forward's fit to the data's action space are resolved and checked as
    training does them."""
    data = options.data
    cache = LatentCache(Path(data.cache).expanduser(), require_complete=False)
    cameras = [camera_key(cache, c) for c in data.cameras] if data.cameras else None
    model = asdict(options.adapter)
    rollforward = model.pop("rollforward")
    check_rollforward(cache.manifest.robot_type, data.action_space, str(rollforward.get("mode")))
    return AdapterConfig.for_cache(
        cache, d_max=data.d_max, rollforward=rollforward, cameras=cameras, **model
    )


def describe(recipe: Recipe, *, batch: int, device: str, repeats: int) -> dict[str, Any]:
    """Summary figures of the recipe's model (kind adapter: :func:`adapter_summary`)."""
    from frtc_train.trainer.distributed import DistInfo, resolve_device

    torch_device = resolve_device(device, DistInfo())  # one line for "gpu" or a missing CUDA
    if recipe.kind == "adapter":
        config = adapter_config(recipe.task)
        summary = adapter_summary(config, batch=batch, repeats=repeats, device=str(torch_device))
        cams = ", ".join(f"{c.key} {c.grid[0]}x{c.grid[1]}x{c.dim}" for c in config.cameras)
        shape = f"cameras [{cams}], state {config.state_dim}, action {config.action_dim}"
        return {**summary, "shape": f"{shape}, d_max {config.d_max}"}
    from frtc_train.trainer.task import TaskContext, build_task

    context = TaskContext(device=torch_device, rank=0, world_size=1,
                          seed=recipe.seed, batch_size=recipe.train.batch_size, num_workers=0,
                          output_dir=Path(recipe.output_dir))  # fmt: skip
    task = build_task(recipe.kind, recipe.task, context)
    try:
        return {"params": count_parameters(task.model), "device": device}
    finally:
        task.close()


def run(args: argparse.Namespace) -> int:
    """Print the summary."""
    args = split_flags(args)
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
