"""``frtc-train [train] RECIPE.yaml [key=value ...]``: train what a recipe describes."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import yaml

from frtc_data.errors import FrtcUserError
from frtc_train.recipe import Recipe, load_recipe, recipe_to_data

HELP = "train an adapter or the demo policy from a recipe (key=value overrides)"
EXAMPLE = "frtc-train recipes/debug.yaml data.cache=outputs/cache train.steps=4"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """RECIPE, overrides, --dry-run."""
    parser.add_argument("recipe", help="recipe YAML (see recipes/)")
    parser.add_argument(
        "overrides", nargs="*", metavar="key=value", help="dotted overrides, e.g. optim.lr=1e-4"
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="validate and print the resolved recipe, then stop"
    )


def run(args: argparse.Namespace) -> int:
    """Load, validate, train (torchrun: one call per rank)."""
    recipe = load_recipe(args.recipe, args.overrides)
    check_rollforward_settings(recipe)
    if args.dry_run:
        print(yaml.safe_dump(recipe_to_data(recipe), sort_keys=False), end="")
        return 0
    check_validate_section(recipe)
    from frtc_train.trainer.loop import run as train

    try:
        out = train(recipe)
    except KeyboardInterrupt:
        say_how_to_resume(recipe)
        raise
    from frtc_train.trainer.distributed import from_environment

    if from_environment().is_main:  # torchrun: one line, not one per rank
        print(f"frtc-train: done; run folder {out}")
    return validate_after_training(recipe, out)


def say_how_to_resume(recipe: Recipe) -> None:
    """After Ctrl-C (rank 0): where the run stands and that the same command continues it."""
    from frtc_train.trainer import checkpoint
    from frtc_train.trainer.distributed import from_environment
    from frtc_train.trainer.loop import CHECKPOINT_DIR

    if not from_environment().is_main:
        return
    last = checkpoint.latest_checkpoint(Path(recipe.output_dir) / CHECKPOINT_DIR)
    if last is None:
        print("frtc-train: stopped before the first checkpoint; the same command starts again")
    else:
        print(f"frtc-train: stopped; the same command resumes from {last} (resume: auto)")


def check_rollforward_settings(recipe: Recipe) -> None:
    """An adapter recipe's ``adapter.rollforward`` mode and option names, checked without the
    cache (the widths they apply to are the cache's, checked when training starts): a
    ``--dry-run`` must not call a misspelt mode or option valid."""
    settings = getattr(getattr(recipe.task, "adapter", None), "rollforward", None)
    if not isinstance(settings, dict):
        return
    from frtc_data.errors import did_you_mean
    from frtc_train.adapter.rollforward import check_options, rollforward_names

    mode, names = str(settings.get("mode")), rollforward_names()
    if mode not in names:
        raise FrtcUserError(
            f"adapter.rollforward.mode '{mode}' is unknown{did_you_mean(mode, names)}; choose "
            f"one of {', '.join(names)}"
        )
    check_options(mode, {k: v for k, v in settings.items() if k != "mode"})


def check_validate_section(recipe: Recipe) -> None:
    """Refuse, before training, what the recipe's ``validate:`` section would refuse after it:
    mode, scene and env names (and an env its suite's package is missing for), compared
    adapters, and delays the policy's chunk or the adapter's ``d_max`` cannot serve."""
    section = getattr(recipe.task, "validate", None)
    if section is None or not section.enabled:
        return
    from frtc_data.sim.scenes import scene_variant
    from frtc_train.cli.validate import parse_compare
    from frtc_train.simeval.modes import DEFAULT_MODES, resolve_modes

    if section.scene is not None:
        scene_variant(section.scene)
    if section.env is not None:
        check_validation_env(section.env)
    labels = parse_compare([f"{label}={folder}" for label, folder in section.compare.items()])
    modes = resolve_modes(list(section.modes or DEFAULT_MODES), tuple(labels))
    if section.env is not None:
        check_env_modes(modes, section.env)
    data = recipe.task.data
    check_validation_delays(section, modes, chunk_size=data.chunk_size, d_max=data.d_max)


def check_validation_env(name: str) -> None:
    """``validate.env`` as ``frtc-train validate --env`` parses it (the task checked against
    the suite's list, the suite's package installed), named by its recipe key."""
    from frtc_data.envs import parse_env_name

    try:
        parse_env_name(name)
    except FrtcUserError as err:
        raise FrtcUserError(f"validate.env: {err}") from err


def check_env_modes(modes: list[Any], env: str) -> None:
    """Refuse the gap modes ``validate --env`` refuses: those that picture the robot and the
    objects at different moments, which only the built-in scene can."""
    from frtc_train.runtime.reveal import mixed_part

    mixed = next((m for m in modes if mixed_part(m.reveal)[0] is not None), None)
    if mixed is not None:
        raise FrtcUserError(
            f"validate.modes: mode {mixed.name} pictures the robot and the objects at different "
            f"moments, which only the built-in MuJoCo scene can; drop it for validate.env {env}"
        )


def check_validation_delays(section: Any, modes: list[Any], *, chunk_size: int, d_max: int) -> None:
    """The validation's own window rules (:func:`delay_problem`, :func:`window_problem`) for
    the section's delays and the policy's chunk, and ``d <= data.d_max`` for the adapter's
    modes."""
    from frtc_train.runtime.futurertc import window_problem
    from frtc_train.simeval.validation import delay_problem

    execute, delay = section.execute, max(section.delays)
    problems = [
        delay_problem(section.delays, execute, any(m.name != "sync" for m in modes)),
        *(window_problem(m.runtime, chunk_size, execute, delay, name=m.name) for m in modes),
    ]
    if any(m.needs_adapter and not m.adapter for m in modes) and delay > d_max:
        problems.append(
            f"delay {delay} is above data.d_max={d_max}, the largest delay the adapter trains "
            "for; raise data.d_max or lower validate.delays"
        )
    found = next((p for p in problems if p), None)
    if found:
        raise FrtcUserError(f"validate: {found}")


def validate_after_training(recipe: Recipe, run_dir: Path) -> int:
    """Run the recipe's ``validate:`` section on rank 0 (0 when there is none)."""
    from frtc_train.trainer.distributed import from_environment

    section = getattr(recipe.task, "validate", None)
    if section is None or not section.enabled or not from_environment().is_main:
        return 0
    stop_at = recipe.train.stop_at
    if stop_at is not None and stop_at < recipe.train.steps:
        print(f"frtc-train: stopped at step {stop_at} of {recipe.train.steps}; not validating yet")
        return 0
    from frtc_train.cli import validate

    policy = recipe.task.policy
    args = validate.section_args(section, Path(run_dir), policy.backend, policy.checkpoint)
    args.env, args.task = section.env, section.task  # as validate --env NAME --task TEXT
    where = f" --env {section.env}" if section.env else ""
    print(f"frtc-train: the recipe's validate: section runs frtc-train validate {run_dir}{where}")
    return validate.run(args)
