"""``frtc-train serve ADAPTER --policy CHECKPOINT --port P``: LeRobot async inference."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from frtc_data.cli.runner import seed_arg

HELP = "serve a frozen policy + adapter over LeRobot's async-inference gRPC protocol"
EXAMPLE = (
    "frtc-train serve outputs/demo_adapter --policy outputs/demo_policy/model --port 8080 "
    "--delay 4 --fps 30"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """ADAPTER, policy, network, timing and runtime options."""
    from frtc_train.runtime.modes import RUNTIME_MODES

    parser.add_argument(
        "checkpoint", type=Path, nargs="?", default=None, metavar="ADAPTER",
        help="exported adapter folder, or the adapter training run folder holding model/ "
        "(optional for the modes that need none: stale, naive_async, rtc)",
    )  # fmt: skip
    parser.add_argument(
        "--policy", type=Path, default=None,
        help="frozen policy checkpoint (default: the run's recipe.yaml policy)",
    )  # fmt: skip
    parser.add_argument(
        "--backend", default=None,
        help="policy backend: demo, smolvla, pi05 (default: the run recipe's, else a LeRobot "
        "--policy checkpoint's type, else demo)",
    )  # fmt: skip
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="port (8080; 0: any free port)")
    parser.add_argument(
        "--delay", type=int, required=True,
        help="d: control steps from an observation to the step its chunk starts at (cover the "
        "round trip + inference; at most the adapter's d_max)",
    )  # fmt: skip
    parser.add_argument("--fps", type=int, default=30, help="control rate of the robot (30)")
    parser.add_argument(
        "--mode", choices=RUNTIME_MODES, default="futurertc", help="runtime mode (futurertc)"
    )
    parser.add_argument("--steps", type=int, default=None, help="Euler steps (policy default)")
    parser.add_argument(
        "--seed", type=seed_arg, default=0, help="flow noise seed per connection (0)"
    )
    parser.add_argument("--device", default="cpu", help="torch device of the policy (cpu)")
    parser.add_argument(
        "--task", default=None,
        help="instruction when a client sends none (VLA backends; default: the checkpoint's)",
    )  # fmt: skip
    parser.add_argument(
        "--option", action="append", default=[], metavar="KEY=VALUE",
        help="policy option (VALUE parsed as JSON) over the run's recipe policy.options, e.g. "
        "--option vlm=ckpt/SmolVLM2-500M --option tokenizer=ckpt/paligemma --option dtype=bfloat16",
    )  # fmt: skip
    parser.add_argument("--rtc-beta", type=float, default=5.0, help="RTC guidance clip (5)")
    parser.add_argument(
        "--noise-scale", type=float, default=1.0, metavar="S",
        help="scale of the flow's initial noise (1: the policy's own sampling; 0: deterministic)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Listen, load the models, serve until Ctrl-C or SIGTERM (exit 0)."""
    from frtc_data.cli.cache_latents import parse_options
    from frtc_train.cli.validate import resolve_adapter, resolve_policy
    from frtc_train.serving.server import stop_server
    from frtc_train.serving.setup import ServeSettings, build_server, with_policy_options

    adapter_dir, run_dir = (
        (None, None) if args.checkpoint is None else resolve_adapter(args.checkpoint)
    )
    backend, policy_dir = resolve_policy(args, run_dir)
    settings = ServeSettings(
        policy_backend=backend, policy_dir=str(policy_dir),
        adapter_dir=None if adapter_dir is None else str(adapter_dir), delay=args.delay,
        mode=args.mode, host=args.host, port=args.port, fps=args.fps, steps=args.steps,
        seed=args.seed, device=args.device, task=args.task, rtc_beta=args.rtc_beta,
        noise_scale=args.noise_scale,
    )  # fmt: skip
    if args.option:
        settings = with_policy_options(settings, parse_options(args.option))
    server, servicer, port = build_server(settings)
    print(
        f"serving {backend} policy {policy_dir} + {adapter_dir or 'no adapter'} "
        f"({args.mode}, d = {args.delay} steps at {args.fps} fps) on {args.host}:{port}",
        flush=True,
    )
    try:
        wait_for_stop()
    finally:
        stop_server(servicer, server)
        print(f"stopped; served {servicer.chunks_sent} chunks", file=sys.stderr)
    return 0


def wait_for_stop() -> None:
    """Block until Ctrl-C (SIGINT) or SIGTERM: both are the normal way to stop the server."""
    stop = threading.Event()
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in signals}
    try:
        while not stop.wait(0.5):
            pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
