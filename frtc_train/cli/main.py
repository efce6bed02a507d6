"""``frtc-train RECIPE.yaml [key=value ...]`` and its verbs (info, validate, serve, ...)."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Sequence

from frtc_data.cli.runner import build_parser, run_cli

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
        args.insert(args.index(first), "train")
    parser = build_parser("frtc-train", "Train FutureRTC adapters and demo policies.", verbs)
    return run_cli(parser, args)


if __name__ == "__main__":
    sys.exit(main())
