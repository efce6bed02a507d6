"""``frtc-train RECIPE.yaml [key=value ...]`` and its verbs (info, validate, serve, ...)."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from frtc_data.cli.runner import USER_ERROR_EXIT, build_parser, run_cli
from frtc_data.errors import did_you_mean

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
    parser = build_parser("frtc-train", "Train FutureRTC adapters and demo policies.", verbs)
    return run_cli(parser, flags_before_overrides(args))


def mistyped_verb(word: str, verbs: Iterable[str]) -> str | None:
    """The error for ``word``, taken for a recipe, when it is no file but near a verb's name."""
    if Path(word).exists() or Path(word).suffix in (".yaml", ".yml"):
        return None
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
