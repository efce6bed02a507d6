"""From folders on disk to a running server: policy + adapter -> runtime -> gRPC server."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError


@dataclass
class ServeSettings:
    """What ``frtc-train serve`` serves and how.

    ``delay``: d, control steps of ``1 / fps`` s between an observation and the step its chunk
    starts at; ``mode``: a :data:`~frtc_train.runtime.futurertc.RUNTIME_MODES` entry; ``task``: the
    instruction used when a client sends none (VLA backends); ``noise_scale``: the flow's initial
    noise scale (1: the policy's own sampling; 0: deterministic chunks); ``policy_options``: the
    policy builder's options (``vlm``, ``tokenizer``, ``dtype``; None: the training run's
    ``policy.options`` when it trained the same backend, see :func:`recipe_policy_options`).
    """

    policy_backend: str
    policy_dir: str
    adapter_dir: str | None
    delay: int
    mode: str = "futurertc"
    host: str = "127.0.0.1"
    port: int = 8080
    fps: int = 30
    steps: int | None = None
    seed: int = 0
    device: str = "cpu"
    task: str | None = None
    rtc_beta: float = 5.0
    noise_scale: float = 1.0
    obs_queue_timeout: float = 2.0
    policy_options: dict[str, Any] | None = None


def build_runtime(settings: ServeSettings) -> Any:
    """The :class:`~frtc_train.runtime.futurertc.FutureRTCRuntime` the server drives."""
    from frtc_train.adapter import FutureRTCAdapter
    from frtc_train.policies.base import build_policy
    from frtc_train.runtime.futurertc import FutureRTCRuntime

    if settings.delay < 1:  # LeRobot's client has run step g before any chunk can arrive
        raise FrtcUserError(
            f"--delay must be >= 1 control step, got {settings.delay}: the robot client runs "
            "the action of the observation's own step before its chunk can arrive; pass the "
            "steps an observation's round trip and inference take"
        )
    adapter = (
        FutureRTCAdapter.from_pretrained(settings.adapter_dir) if settings.adapter_dir else None
    )
    if adapter is not None and settings.delay > adapter.config.d_max:  # before the policy loads
        raise FrtcUserError(
            f"--delay {settings.delay} is above the adapter's d_max ({adapter.config.d_max}); "
            f"lower --delay to at most {adapter.config.d_max} or serve an adapter trained with "
            "a larger d_max"
        )
    policy = build_policy(
        settings.policy_backend, Path(settings.policy_dir), **policy_options(settings)
    )
    check_shifted_delay(settings.mode, settings.delay, int(policy.chunk_size))
    return FutureRTCRuntime(
        policy, adapter, execute=1, delay=settings.delay, mode=settings.mode,
        steps=settings.steps, seed=settings.seed, rtc_beta=settings.rtc_beta,
        noise_scale=settings.noise_scale,
    )  # fmt: skip


def check_shifted_delay(mode: str, delay: int, chunk_size: int) -> None:
    """Refuse a ``--delay`` that leaves nothing of the chunk in a mode that skips ``A[0:d]``."""
    from frtc_train.runtime.modes import SHIFTED_MODES

    if mode in SHIFTED_MODES and delay >= chunk_size:
        raise FrtcUserError(
            f"--delay {delay} leaves no action of the policy's {chunk_size}-action chunk in mode "
            f"{mode} (it drops the first d); lower --delay below {chunk_size}"
        )


def policy_options(settings: ServeSettings) -> dict[str, Any]:
    """The served policy's builder options: ``policy_options`` (or the run's), device, task."""
    chosen = settings.policy_options
    options = dict(recipe_policy_options(settings) if chosen is None else chosen)
    options["device"] = settings.device
    if settings.task is not None:
        if settings.policy_backend == "demo":
            raise FrtcUserError("the demo policy takes no --task; drop it")
        options["task"] = settings.task
    return options


def with_policy_options(settings: ServeSettings, given: dict[str, Any]) -> ServeSettings:
    """``settings`` whose policy options are the run's ``policy.options`` updated by ``given``
    (``serve --option KEY=VALUE``); ``device`` and ``task`` stay the server's own flags."""
    for key in ("device", "task"):
        if key in given:
            raise FrtcUserError(f"--option {key}=... is a flag of serve: pass --{key} instead")
    merged = {**recipe_policy_options(settings), **given}
    return replace(settings, policy_options=merged)


def recipe_policy_options(settings: ServeSettings) -> dict[str, Any]:
    """``policy.options`` of the run that trained the adapter, when it trained this backend.

    They say where the checkpoint's VLM / tokenizer live offline (``vlm=DIR``,
    ``tokenizer=DIR``), its compute ``dtype`` and default ``task`` (``--task`` overrides it);
    ``device`` is the server's own.
    """
    import yaml

    from frtc_train.recipe.loader import RESOLVED_FILE

    if settings.adapter_dir is None:
        return {}
    adapter = Path(settings.adapter_dir)
    runs = (adapter.parent, adapter.parent.parent.parent)  # run/model, run/checkpoints/N/model
    recipe = next((r / RESOLVED_FILE for r in runs if (r / RESOLVED_FILE).is_file()), None)
    if recipe is None:
        return {}
    policy = (yaml.safe_load(recipe.read_text()) or {}).get("policy") or {}
    if policy.get("backend") != settings.policy_backend:
        return {}
    options = dict(policy.get("options") or {})
    options.pop("device", None)
    return options


def build_server(settings: ServeSettings, runtime: Any | None = None) -> tuple[Any, Any, int]:
    """``(grpc server, FutureRTCPolicyServer, bound port)``, already listening.

    The port is bound before the models load (``runtime`` None: :func:`build_runtime`), so a
    taken port or a bad flag fails at once.
    """
    from lerobot.async_inference.configs import PolicyServerConfig

    from frtc_train.serving.server import FutureRTCPolicyServer, listen, start_server

    if settings.fps < 1:
        raise FrtcUserError(f"--fps must be >= 1, got {settings.fps}")
    if not 0 <= settings.port <= 65535:
        raise FrtcUserError(f"--port must be in 0..65535 (0: any free port), got {settings.port}")
    config = PolicyServerConfig(
        host=settings.host, port=max(1, settings.port), fps=settings.fps, inference_latency=0.0,
        obs_queue_timeout=settings.obs_queue_timeout,
    )  # fmt: skip
    server, port = listen(settings.host, settings.port)
    try:
        servicer = FutureRTCPolicyServer(
            config, runtime or build_runtime(settings), seed=settings.seed
        )
        start_server(servicer, server)
    except BaseException:
        server.stop(grace=None)  # free the port
        raise
    return server, servicer, port
