"""``frtc-train info RECIPE.yaml | RUN``: the model a recipe trains, or what a run has trained
(its progress, checkpoints and last held-out row): parameter count and measured latency.

The heavy imports (torch, through the adapter) wait until ``run``: building the parser for
``frtc-train --help`` must stay fast.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from frtc_data.errors import FrtcUserError
from frtc_train.recipe import Recipe, load_recipe

if TYPE_CHECKING:
    from frtc_train.adapter import AdapterConfig
    from frtc_train.adapter.options import AdapterTaskOptions
    from frtc_train.trainer.run_info import RunStatus

HELP = "print a recipe's or a trained run's model: size, measured latency, a run's progress"
EXAMPLE = "frtc-train info recipes/smolvla_adapter.yaml data.cache=outputs/cache --device cuda"
POINT_AT = (
    "pass a recipe YAML, a run folder (its output_dir), one of its checkpoints/step_* folders "
    "or an exported model/ folder"
)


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
    """RECIPE (or a run, checkpoint or model folder), overrides, --batch, --device, --repeats
    (flags also among the overrides)."""
    parser.add_argument(
        "recipe", metavar="RECIPE|RUN",
        help="recipe YAML, or a run folder, a checkpoints/step_* folder or an exported model/",
    )  # fmt: skip
    parser.add_argument(  # REMAINDER: argparse cannot gather positionals a flag interrupts
        "overrides", nargs=argparse.REMAINDER, metavar="key=value",
        help="dotted overrides of a recipe; the flags may come among them",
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
    parser.add_argument("--debug", action="store_true")
    parser.add_argument("overrides", nargs="*")
    debug = bool(getattr(args, "debug", False))
    parser.set_defaults(batch=args.batch, device=args.device, repeats=args.repeats, debug=debug)
    rest = parser.parse_intermixed_args(args.overrides)
    args.debug = rest.debug  # the CLI runner reads it from the namespace it parsed
    return argparse.Namespace(**{**vars(args), **vars(rest)})


def adapter_config(options: AdapterTaskOptions) -> AdapterConfig:
    """The adapter config a recipe trains (shapes from the cache manifest); camera short
    names and the roll-forward's fit to the data's action space are resolved and checked as
    training does them."""
    from frtc_data.cache.format import LatentCache
    from frtc_train.adapter import AdapterConfig
    from frtc_train.adapter.action_space import check_rollforward
    from frtc_train.adapter.task import camera_key

    data = options.data
    cache = LatentCache(Path(data.cache).expanduser(), require_complete=False)
    cameras = [camera_key(cache, c) for c in data.cameras] if data.cameras else None
    model = asdict(options.adapter)
    rollforward = model.pop("rollforward")
    check_rollforward(cache.manifest.robot_type, data.action_space, str(rollforward.get("mode")))
    return AdapterConfig.for_cache(
        cache, d_max=data.d_max, rollforward=rollforward, cameras=cameras, **model
    )


def summarise_adapter(
    config: AdapterConfig, *, batch: int, device: str, repeats: int
) -> dict[str, Any]:
    """:func:`adapter_summary` of ``config`` and its ``shape`` line."""
    from frtc_train.adapter import adapter_summary
    from frtc_train.trainer.distributed import DistInfo, resolve_device

    torch_device = resolve_device(device, DistInfo())  # one line for "gpu" or a missing CUDA
    summary = adapter_summary(config, batch=batch, repeats=repeats, device=str(torch_device))
    cams = ", ".join(f"{c.key} {c.grid[0]}x{c.grid[1]}x{c.dim}" for c in config.cameras)
    shape = f"cameras [{cams}], state {config.state_dim}, action {config.action_dim}"
    return {**summary, "shape": f"{shape}, d_max {config.d_max}"}


def describe(recipe: Recipe, *, batch: int, device: str, repeats: int) -> dict[str, Any]:
    """Summary figures of the recipe's model (kind adapter: :func:`adapter_summary`)."""
    from frtc_train.adapter import count_parameters
    from frtc_train.trainer.distributed import DistInfo, resolve_device

    if recipe.kind == "adapter":
        config = adapter_config(recipe.task)
        return summarise_adapter(config, batch=batch, device=device, repeats=repeats)
    from frtc_train.trainer.task import TaskContext, build_task

    torch_device = resolve_device(device, DistInfo())
    context = TaskContext(device=torch_device, rank=0, world_size=1,
                          seed=recipe.seed, batch_size=recipe.train.batch_size, num_workers=0,
                          output_dir=Path(recipe.output_dir))  # fmt: skip
    task = build_task(recipe.kind, recipe.task, context)
    try:
        return {"params": count_parameters(task.model), "device": device}
    finally:
        task.close()


def what_it_is(path: Path) -> str:
    """``recipe``, ``run``, ``checkpoint``, ``model`` (an exported adapter) or ``policy`` (a
    frtc demo policy checkpoint) for what ``info`` describes; anything else a user may point
    at (a cache, a dataset, a LeRobot checkpoint, an empty folder) is a one-line error naming
    what it is and the command that describes it."""
    from frtc_train.adapter.model import CONFIG_FILE
    from frtc_train.trainer.checkpoint import STATE_FILE
    from frtc_train.trainer.loop import is_run_folder

    if not path.is_dir():
        return "recipe"  # a file (or nothing): the recipe loader words its errors
    if path.name.startswith(".tmp-step_"):
        raise FrtcUserError(
            f"{path} is a checkpoint that was still being written (by a run killed mid-write, "
            f"or one writing now), not a checkpoint; the next run deletes it: pass the run "
            f"folder {path.parent.parent} or a complete step_* folder"
        )
    if (path / STATE_FILE).is_file() or path.name.startswith("step_"):
        return "checkpoint"
    if (path / CONFIG_FILE).is_file():
        return "model"
    if demo_policy_config(path) is not None:
        return "policy"
    if is_run_folder(path):
        return "run"
    raise FrtcUserError(f"{path} {not_a_run(path)}; {POINT_AT}")


def demo_policy_config(path: Path) -> dict[str, Any] | None:
    """The ``config.json`` of a frtc demo policy checkpoint ``path``, else None."""
    from frtc_train.policies.demo_policy.model import KIND

    try:
        data = json.loads((path / "config.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) and data.get("kind") == KIND else None


def print_policy(folder: Path) -> int:
    """A demo policy checkpoint's inputs, chunk and parameters (from its files' headers)."""
    from safetensors import SafetensorError, safe_open

    config = demo_policy_config(folder) or {}
    encoder, policy = config.get("encoder") or {}, config.get("policy") or {}
    cameras = ", ".join(str(c) for c in encoder.get("cameras", []))
    size = "x".join(str(v) for v in policy.get("frame_size") or encoder.get("image_size") or [])
    fps = policy.get("fps")
    print(f"policy      {folder} (frtc demo policy, {policy.get('robot_type') or 'no robot_type'})")
    print(f"inputs      cameras [{cameras}] at {size}, state {policy.get('state_dim')}")
    print(f"chunk       {policy.get('chunk_size')} actions of width {policy.get('action_dim')} "
          f"({'relative to the state' if policy.get('relative') else 'as stored'}), "
          f"{'at ' + format(fps, 'g') + ' fps' if fps else 'rate not recorded'}")  # fmt: skip
    try:
        with safe_open(str(folder / "model.safetensors"), framework="pt") as weights:
            names = weights.keys()  # a safe_open handle is not iterable
            params = sum(math.prod(weights.get_slice(k).get_shape()) for k in names)
    except (OSError, SafetensorError) as err:
        raise FrtcUserError(f"{folder / 'model.safetensors'} cannot be read ({err})") from err
    print(f"parameters  {params:,} ({params / 1e6:.2f} M)")
    return 0


def not_a_run(path: Path) -> str:
    """What folder ``path`` is, when it is none of the folders ``info`` describes."""
    if (path / "manifest.json").is_file():
        return (
            "is a latent cache, not a recipe or run: frtc-data cache-info describes it, and "
            f"frtc-train info RECIPE data.cache={path} the adapter a recipe trains on it"
        )
    if (path / "meta" / "info.json").is_file():
        return (
            "is a LeRobot dataset, not a recipe or run: frtc-data cache-latents makes the latent "
            "cache an adapter recipe trains on"
        )
    config = path / "config.json"
    kind = ""
    if config.is_file():
        try:
            data = json.loads(config.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            data = {}
        kind = str(data.get("type") or data.get("kind") or "") if isinstance(data, dict) else ""
    if kind:
        return (
            f"is a {kind} policy checkpoint, not a recipe or run: an adapter recipe names it as "
            "policy.checkpoint (frtc-train info RECIPE policy.checkpoint=... describes the "
            "adapter)"
        )
    if not any(path.iterdir()):
        return "is an empty folder (a run that has not started writes nothing there)"
    return "is not a frtc-train run, checkpoint or exported model"


def describe_trained(path: Path, what: str, args: argparse.Namespace) -> int:
    """Print what run, checkpoint or exported model ``path`` holds."""
    from frtc_train.trainer.run_info import checkpoint_status, run_status

    if args.overrides:
        raise FrtcUserError(
            f"{path} is a {what} folder, not a recipe: key=value overrides apply to a recipe "
            "only (the run's recipe.yaml is one)"
        )
    flags = {"batch": args.batch, "device": args.device, "repeats": args.repeats}
    if what == "policy":
        return print_policy(path)
    if what == "model":
        print(f"model       {path}")
        return print_model(path, flags)
    status = run_status(path) if what == "run" else checkpoint_status(path)
    print_status(status, what)
    if status.model is None:
        return 0
    if status.kind and status.kind != "adapter":
        print(f"model       {status.model} ({status.kind})")
        return print_policy(status.model) if demo_policy_config(status.model) else 0
    print(f"model       {status.model}")
    return print_model(status.model, flags)


def print_status(status: RunStatus, what: str) -> None:
    """The run's lines: kind, progress, checkpoints, the last held-out row."""
    print(f"run         {status.folder} (kind {status.kind or 'unknown'})")
    total = f" of {status.total}" if status.total is not None else ""
    step = "no checkpoint yet" if status.checkpoint is None else f"step {status.step}{total}"
    if status.holder:
        state = f"training now ({status.holder})"
    elif status.checkpoint is None:
        state = "its training command starts it again"
    elif status.finished:
        state = "finished"
    elif what == "checkpoint" or status.damaged:
        state = f"resume={status.checkpoint.parent.name}/{status.checkpoint.name} continues it"
        state = f"stopped at its newest usable checkpoint; {state}" if status.damaged else state
    else:
        state = "stopped; its training command resumes it (resume: auto)"
    print(f"progress    {step}: {state}")
    if status.damaged:
        print(f"damaged     {status.damaged}")
    if what == "checkpoint":
        print(f"checkpoint  {status.checkpoint} (written by {status.world_size} process(es); "
              "resume it with as many)")  # fmt: skip
    if status.checkpoints:
        print(f"checkpoints {', '.join(p.name for p in status.checkpoints)}")
    row = status.evaluation
    if row:
        pairs = [("latent_mse", "latent_mse_stale", "stale"),
                 ("state_mse", "state_mse_rollforward", "roll-forward"),
                 ("readout_mse", "readout_mse_stale", "stale")]  # fmt: skip
        shown = [f"{k} {row[k]:.4g} ({label} {row[b]:.4g})" for k, b, label in pairs
                 if isinstance(row.get(k), float) and isinstance(row.get(b), float)]  # fmt: skip
        if shown:
            print(f"eval        step {row['step']}: {', '.join(shown)}")


def print_model(folder: Path, flags: dict[str, Any]) -> int:
    """The exported adapter's shape, parameters and latency (from its config, no weights)."""
    from frtc_train.adapter import FutureRTCAdapter

    config = FutureRTCAdapter.load_config(folder)
    print_summary(summarise_adapter(config, **flags), flags["repeats"])
    return 0


def print_summary(info: dict[str, Any], repeats: int) -> None:
    """The shape, parameter and latency lines of :func:`describe`."""
    if "shape" in info:
        print(f"shape       {info['shape']}")
    print(f"parameters  {info['params']:,} ({info['params'] / 1e6:.2f} M)")
    if "params_scm" in info:
        print(f"  SCM       {info['params_scm']:,}")
        print(f"  OPM       {info['params_opm']:,}")
    if "latency_ms" in info:
        print(f"latency     {info['latency_ms']:.2f} ms per forward (batch {info['batch']}, "
              f"{info['device']}, median of {repeats})")  # fmt: skip


def within_run(path: Path) -> Path:
    """A run's ``checkpoints/`` folder or its ``checkpoints/latest`` file -> the run folder
    (the file was read as a recipe, the folder refused as "not a run"); ``path`` otherwise."""
    from frtc_train.trainer.checkpoint import LATEST_FILE
    from frtc_train.trainer.loop import CHECKPOINT_DIR, is_run_folder

    folder = path.parent if path.name == LATEST_FILE and path.is_file() else path
    if folder.name == CHECKPOINT_DIR and folder.is_dir() and is_run_folder(folder.parent):
        return folder.parent
    return path


def run(args: argparse.Namespace) -> int:
    """Print the summary."""
    args = split_flags(args)
    path = within_run(Path(args.recipe).expanduser())
    if path.is_file() and path.suffix in (".safetensors", ".json", ".jsonl"):
        with contextlib.suppress(FrtcUserError):  # a file of a run, a checkpoint or a model:
            what_it_is(path.parent)  # describe that folder
            path = path.parent
    what = what_it_is(path)
    if what != "recipe":
        return describe_trained(path, what, args)
    recipe = load_recipe(args.recipe, args.overrides)
    info = describe(recipe, batch=args.batch, device=args.device, repeats=args.repeats)
    print(f"recipe      {args.recipe} (kind {recipe.kind})")
    print_summary(info, args.repeats)
    return 0
