"""``frtc-data``: convert recordings, inspect them, cache latents, record and replay the sim."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from frtc_data.cli.runner import build_parser, run_cli

VERBS = {
    "convert": "frtc_data.cli.convert",
    "inspect": "frtc_data.cli.inspect",
    "record-sim": "frtc_data.cli.record_sim",
    "record-env": "frtc_data.cli.record_env",
    "replay": "frtc_data.cli.replay",
    "cache-latents": "frtc_data.cli.cache_latents",
    "cache-info": "frtc_data.cli.cache_info",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``frtc-data``."""
    parser = build_parser(
        "frtc-data",
        "frtc data pipeline: teleop recordings -> LeRobot v3 datasets -> latent caches.",
        _available(VERBS),
    )
    return run_cli(parser, argv)


def _available(verbs: dict[str, str]) -> dict[str, str]:
    """Keep the verbs whose module is installed (lets verbs land one issue at a time)."""
    import importlib.util

    return {name: mod for name, mod in verbs.items() if importlib.util.find_spec(mod) is not None}


if __name__ == "__main__":
    sys.exit(main())
