"""``frtc-train [train] RECIPE.yaml [key=value ...]``: train what a recipe describes."""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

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
    if args.dry_run:
        print(yaml.safe_dump(recipe_to_data(recipe), sort_keys=False), end="")
        return 0
    from frtc_train.trainer.loop import run as train

    out = train(recipe)
    print(f"frtc-train: done; run folder {out}")
    return validate_after_training(recipe, out)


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
    print(f"frtc-train: the recipe's validate: section runs frtc-train validate {run_dir}")
    return validate.run(args)
