"""``frtc-train [train] RECIPE.yaml [key=value ...]``: train what a recipe describes."""

from __future__ import annotations

import argparse

import yaml

from frtc_train.recipe import load_recipe, recipe_to_data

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
    return 0
