"""``frtc-train RECIPE.yaml [key=value ...]`` and its verbs (info, validate, serve, ...)."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from frtc_data.cli.runner import USER_ERROR_EXIT, build_parser, run_cli
from frtc_data.errors import did_you_mean

DESCRIPTION = "Train FutureRTC adapters and demo policies."

VERBS = {
    "train": "frtc_train.cli.train",
    "info": "frtc_train.cli.info",
    "evaluate-policy": "frtc_train.cli.evaluate_policy",
    "validate": "frtc_train.cli.validate",
    "record-rollouts": "frtc_train.cli.record_rollouts",
    "serve": "frtc_train.cli.serve",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: ``frtc-train recipe.yaml`` is shorthand for ``frtc-train train recipe.yaml``."""
    args = list(sys.argv[1:] if argv is None else argv)
    verbs = {n: m for n, m in VERBS.items() if importlib.util.find_spec(m) is not None}
    first = next((a for a in args if not a.startswith("-")), None)
    if first is not None and first not in verbs:
        typo = mistyped_verb(first, verbs)
        if typo:
            print(f"frtc-train: error: {typo}", file=sys.stderr)
            return USER_ERROR_EXIT
        args.insert(args.index(first), "train")
    verb = next((a for a in args if not a.startswith("-")), None)
    if verb is None or {"-h", "--help"} & set(args[: args.index(verb)]):
        return run_cli(verb_list_parser(verbs), args)  # frtc-train --help: the verbs
    parser = build_parser("frtc-train", DESCRIPTION, {verb: verbs[verb]})
    return run_cli(parser, flags_before_overrides(args))


def verb_list_parser(verbs: dict[str, str]) -> argparse.ArgumentParser:
    """The parser of ``frtc-train --help``: every verb with its one-line help, none of their
    arguments. A verb's arguments are built only when it runs (or prints its own ``--help``):
    some import torch to list their choices, seconds that a call of another verb must not
    wait for."""
    parser = argparse.ArgumentParser(prog="frtc-train", description=DESCRIPTION)
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    for name, module_path in verbs.items():
        sub.add_parser(name, help=importlib.import_module(module_path).HELP)
    return parser


def mistyped_verb(word: str, verbs: Iterable[str]) -> str | None:
    """The error for ``word``, taken for a recipe, when it is no file but near a verb's name."""
    if Path(word).exists() or Path(word).suffix in (".yaml", ".yml"):
        return None
    if "=" in word and not word.startswith("="):  # an override written before its recipe
        return (
            f"'{word}' is an override: give the recipe first, then key=value overrides "
            f"(frtc-train RECIPE.yaml {word})"
        )
    hint = did_you_mean(word, list(verbs))
    if not hint:
        return None
    return f"'{word}' is neither a verb nor a recipe file{hint}; see frtc-train --help"


def flags_before_overrides(args: list[str]) -> list[str]:
    """``train RECIPE key=v --dry-run key=w`` -> ``train --dry-run RECIPE key=v key=w``: argparse
    cannot gather positionals that a flag interrupts (every flag of ``train`` is a switch)."""
    verb = next((a for a in args if not a.startswith("-")), None)
    if verb != "train":
        return args
    at = args.index(verb) + 1
    rest = args[at:]
    flags = [a for a in rest if a.startswith("-")]
    return [*args[:at], *flags, *[a for a in rest if not a.startswith("-")]]


if __name__ == "__main__":
    sys.exit(main())
