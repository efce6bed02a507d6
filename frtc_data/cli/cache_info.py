"""``frtc-data cache-info``: summarise a latent cache."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "summarise a latent cache: episodes, frames, completeness, size, cameras"
EXAMPLE = "frtc-data cache-info outputs/sim_cache"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the verb."""
    parser.add_argument("cache", type=Path, help="latent cache folder")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    """Print the summary."""
    from frtc_data.cache.info import cache_summary, format_summary

    summary = cache_summary(args.cache)
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0
