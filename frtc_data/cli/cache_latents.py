"""``frtc-data cache-latents``: encode every frame of a dataset once into a latent cache."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError

HELP = "encode a LeRobot dataset's camera frames with a frozen encoder into a latent cache"
EXAMPLE = (
    "frtc-data cache-latents outputs/sim_dataset --encoder demo --checkpoint runs/demo_policy "
    "--output outputs/sim_cache --dtype float16"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the verb."""
    from frtc_data.encoders.base import encoder_names

    parser.add_argument("dataset", type=Path, help="LeRobot v3 dataset root folder")
    parser.add_argument("--encoder", required=True, help=f"one of {', '.join(encoder_names())}")
    parser.add_argument("--checkpoint", type=Path, help="encoder/policy weights folder")
    parser.add_argument(
        "--output", required=True, type=Path, help="cache folder (resumed if present)"
    )
    parser.add_argument(
        "--cameras", nargs="+", help="camera keys or short names (default: every RGB video camera)"
    )
    parser.add_argument("--batch-size", type=int, default=64, help="frames per encoder call")
    parser.add_argument(
        "--device", default="auto", help="auto (CUDA if present), cpu, cuda, cuda:N"
    )
    parser.add_argument("--dtype", default="float16", choices=["float16", "bfloat16"])
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="encoder option (VALUE parsed as JSON), e.g. --option grid=[6,8] --option patch=2",
    )
    parser.add_argument("--state-key", default="observation.state", help="state feature")
    parser.add_argument("--action-key", default="action", help="action feature")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument(
        "--encoder-threads",
        type=int,
        help="torch threads of a CPU encoder (default: cores - 1, one core decodes)",
    )


def parse_options(items: list[str]) -> dict[str, Any]:
    """``["grid=[6,8]", "patch=2"]`` -> ``{"grid": [6, 8], "patch": 2}``."""
    options: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise FrtcUserError(f"--option '{item}' is not KEY=VALUE")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def run(args: argparse.Namespace) -> int:
    """Build or resume the cache."""
    from frtc_data.cache.build import CacheRequest, build_cache

    request = CacheRequest(
        dataset=args.dataset,
        encoder=args.encoder,
        output=args.output,
        checkpoint=args.checkpoint,
        cameras=args.cameras,
        batch_size=args.batch_size,
        device=args.device,
        dtype=args.dtype,
        options=parse_options(args.option),
        state_key=args.state_key,
        action_key=args.action_key,
        progress=not args.no_progress,
        encoder_threads=args.encoder_threads,
    )
    report = build_cache(request)
    if report.episodes_skipped == report.episodes_total:
        print(f"{report.output}: already complete ({report.episodes_total} episodes)")
        return 0
    print(
        f"{report.output}: encoded {report.episodes_encoded} episodes ({report.frames_encoded} "
        f"camera frames, {report.frames_per_second:.0f} frames/s); {report.episodes_skipped} of "
        f"{report.episodes_total} were already complete",
        file=sys.stdout,
    )
    return 0
