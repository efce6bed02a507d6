"""``demo``: frtc's own small flow-matching action-chunk policy for the simulated scene.

Architecture: the demo conv encoder (:mod:`frtc_data.encoders.demo`) turns each camera into a
token grid ``[B, T, D]`` (the latent frtc swaps); a head reads every grid through a spatial
softmax (``K`` keypoints ``[B, K, 2]`` per camera) plus a mean-pooled feature, joins the
normalised state into a context vector, and a flow MLP maps ``(x, tau, context)`` to a
velocity over ``H`` joint targets.

Flow time (as LeRobot/openpi): ``x_tau = tau * eps + (1 - tau) * A``, tau = 1 is noise,
``u = eps - A``, ``A_hat = x_tau - tau * v``. The flow's action space is state-independent:
``A' = (A - mu[h]) / sigma[h]`` per chunk step ``h`` and action dim, with ``mu``/``sigma``
the statistics of ``a[t + h] - s[t]`` (targets relative to the current joints). With
``S' = s / sigma[h]``, ``A' = A_rel' + S'`` where ``A_rel' = (A - s - mu[h]) / sigma[h]`` is
unit-scale, and the velocity is reparametrised exactly as
``v(x, tau | s) = v_rel(x - (1 - tau) * S', tau) - S'`` so the network only ever sees
relative, unit-scale chunks (``relative: false`` uses ``S' = 0``, absolute targets).

Checkpoint folder::

    config.json         {"kind": "frtc-demo-policy", "encoder": {...}, "policy": {...}}
    model.safetensors   "encoder.*" (shared layout with cache-latents) and "head.*" tensors
    stats.json          state mean/std [S], flow mean/std [H, A], aux mean/std [K_aux]
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from frtc_data.encoders.demo import (
    CONFIG_FILE,
    PREFIX,
    WEIGHTS_FILE,
    DemoEncoderConfig,
    DemoEncoderNet,
)
from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import Latents, register_policy

KIND = "frtc-demo-policy"
POLICY_KEY = "policy"  # section of config.json holding DemoPolicyConfig
HEAD_PREFIX = "head."
STATS_FILE = "stats.json"
STAT_NAMES = ("state_mean", "state_std", "flow_mean", "flow_std", "aux_mean", "aux_std")


@dataclass
class DemoPolicyConfig:
    """Shapes and widths of the policy head (the encoder has its own config)."""

    state_dim: int  # S
    action_dim: int  # A
    chunk_size: int = 16  # H
    relative: bool = True  # flow over targets relative to the current state (needs A == S)
    keypoints: int = 32  # spatial-softmax keypoints per camera
    pooled: int = 32  # width of the mean-pooled feature per camera
    context: int = 256  # context vector width
    hidden: int = 512  # flow MLP width
    depth: int = 3  # flow MLP hidden layers
    time_dim: int = 64  # sinusoidal tau embedding width (even)
    aux_dim: int = 0  # training-only auxiliary targets predicted from the context (0: none)
    num_steps: int = 10  # default Euler steps of sample()
    frame_size: list[int] | None = None  # [H, W] of the training frames (closed-loop rendering)
    robot_type: str | None = None  # the training dataset's robot_type (which built-in scene)
    fps: float | None = None  # the training dataset's rate: one chunk step is 1 / fps seconds

    def __post_init__(self) -> None:
        sizes = ("state_dim", "action_dim", "chunk_size", "keypoints", "pooled", "context")
        for name in (*sizes, "hidden", "depth", "time_dim", "num_steps"):
            if int(getattr(self, name)) < 1:
                raise FrtcUserError(f"demo policy config: {name} must be >= 1")
        if self.aux_dim < 0 or self.time_dim % 2:
            raise FrtcUserError("demo policy config: aux_dim must be >= 0 and time_dim even")
        if self.relative and self.action_dim != self.state_dim:
            raise FrtcUserError(
                f"demo policy config: relative=true needs action_dim == state_dim (got "
                f"{self.action_dim} and {self.state_dim}); set relative: false"
            )

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> DemoPolicyConfig:
        """Build from a JSON dict, naming unknown keys."""
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise FrtcUserError(f"demo policy config: unknown key(s) {', '.join(sorted(unknown))}")
        return cls(**data)


def _mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with SiLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


def _grid_coords(gh: int, gw: int) -> torch.Tensor:
    """Token centres ``[T, 2]`` (x, y) in ``[-1, 1]``, row-major like the latents."""
    ys = (torch.arange(gh, dtype=torch.float32) + 0.5) / gh * 2 - 1
    xs = (torch.arange(gw, dtype=torch.float32) + 0.5) / gw * 2 - 1
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx.reshape(-1), yy.reshape(-1)], dim=-1)


class CameraReadout(nn.Module):
    """Latents ``[B, T, D]`` -> spatial-softmax keypoints + pooled feature ``[B, 2K + P]``."""

    coords: torch.Tensor  # [T, 2] buffer

    def __init__(self, dim: int, grid: tuple[int, int], keypoints: int, pooled: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.logits = nn.Linear(dim, keypoints)
        self.pool = nn.Linear(dim, pooled)
        self.register_buffer("coords", _grid_coords(*grid), persistent=False)

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        """``[B, T, D]`` -> ``[B, 2K + P]``."""
        tokens = self.norm(latents.float())
        attention = torch.softmax(self.logits(tokens), dim=1)  # [B, T, K]
        keypoints = torch.einsum("btk,tc->bkc", attention, self.coords)  # [B, K, 2]
        pooled = self.pool(tokens).mean(dim=1)  # [B, P]
        return torch.cat([keypoints.flatten(1), pooled], dim=-1)


def tau_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding ``[B] -> [B, dim]`` (frequencies 1 .. 1000)."""
    half = dim // 2
    freqs = torch.exp(torch.linspace(0.0, math.log(1000.0), half, device=tau.device))
    angles = tau.float()[:, None] * freqs[None, :] * math.pi
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class FlowHead(nn.Module):
    """Context from latents and state; relative velocity from ``(x_rel, tau, context)``."""

    def __init__(
        self, config: DemoPolicyConfig, cameras: list[str], dim: int, grid: tuple[int, int]
    ) -> None:
        super().__init__()
        self.config = config
        self.cameras = list(cameras)
        self.readouts = nn.ModuleList(
            [CameraReadout(dim, grid, config.keypoints, config.pooled) for _ in cameras]
        )
        width = len(cameras) * (2 * config.keypoints + config.pooled) + config.state_dim
        self.context_net = nn.Sequential(
            _mlp([width, config.context, config.context]), nn.LayerNorm(config.context)
        )
        flat = config.chunk_size * config.action_dim
        hidden = [config.hidden] * config.depth
        self.flow = _mlp([flat + config.time_dim + config.context, *hidden, flat])
        self.aux = nn.Linear(config.context, config.aux_dim) if config.aux_dim else None

    def readout(self, latents: Latents) -> torch.Tensor:
        """What the head reads of the latents: the cameras' readouts side by side ``[B, F]``."""
        parts = [
            readout(latents[c]) for c, readout in zip(self.cameras, self.readouts, strict=True)
        ]
        return torch.cat(parts, dim=-1)

    def context(self, latents: Latents, state_norm: torch.Tensor) -> torch.Tensor:
        """Latents per camera ``[B, T, D]`` and normalised state ``[B, S]`` -> ``[B, C]``."""
        return self.context_net(torch.cat([self.readout(latents), state_norm.float()], dim=-1))

    def velocity(self, x_rel: torch.Tensor, tau: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        """``x_rel [B, H, A], tau [B], ctx [B, C]`` -> relative velocity ``[B, H, A]``."""
        b = x_rel.shape[0]
        inputs = [x_rel.float().reshape(b, -1), tau_embedding(tau, self.config.time_dim), ctx]
        return self.flow(torch.cat(inputs, dim=-1)).reshape(x_rel.shape)


class DemoPolicyNet(nn.Module):
    """Trainable demo policy: encoder + flow head + normalisation statistics (buffers)."""

    state_mean: torch.Tensor  # [S]
    state_std: torch.Tensor  # [S]
    flow_mean: torch.Tensor  # [H, A]
    flow_std: torch.Tensor  # [H, A]
    aux_mean: torch.Tensor  # [K_aux]
    aux_std: torch.Tensor  # [K_aux]

    def __init__(
        self,
        encoder_config: DemoEncoderConfig,
        config: DemoPolicyConfig,
        stats: dict[str, torch.Tensor] | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.encoder = DemoEncoderNet(encoder_config)
        self.head = FlowHead(config, encoder_config.cameras, encoder_config.dim, self.encoder.grid)
        h, a, s, k = config.chunk_size, config.action_dim, config.state_dim, config.aux_dim
        shapes = {"state": (s,), "flow": (h, a), "aux": (k,)}
        for name, shape in shapes.items():
            self.register_buffer(f"{name}_mean", torch.zeros(shape), persistent=False)
            self.register_buffer(f"{name}_std", torch.ones(shape), persistent=False)
        if stats is not None:
            self.set_stats(stats)

    @property
    def cameras(self) -> list[str]:
        """Camera keys in the policy's order."""
        return list(self.encoder.config.cameras)

    def set_stats(self, stats: dict[str, torch.Tensor]) -> None:
        """Copy normalisation statistics (shapes as the buffers; std floored at 1e-6)."""
        for name in STAT_NAMES:
            buffer = getattr(self, name)
            value = torch.as_tensor(stats[name], dtype=torch.float32)
            if value.shape != buffer.shape:
                raise FrtcUserError(
                    f"demo policy stats: '{name}' has shape {list(value.shape)}, expected "
                    f"{list(buffer.shape)}"
                )
            if name.endswith("_std"):
                value = value.clamp(min=1e-6)
            buffer.copy_(value)

    def stats(self) -> dict[str, torch.Tensor]:
        """The normalisation statistics (CPU copies)."""
        return {name: getattr(self, name).detach().cpu().clone() for name in STAT_NAMES}

    # -- flow space --------------------------------------------------------------------
    def state_offset(self, state: torch.Tensor) -> torch.Tensor:
        """``S' = s / sigma[h]`` ``[B, H, A]`` (zeros when not relative)."""
        b, h, a = state.shape[0], self.config.chunk_size, self.config.action_dim
        if not self.config.relative:
            return state.new_zeros((b, h, a), dtype=torch.float32)
        return state.float()[:, None, :] / self.flow_std[None]

    def to_flow(self, chunk: torch.Tensor) -> torch.Tensor:
        """Raw chunk ``[B, H, A]`` -> flow space ``A' = (A - mu) / sigma``."""
        return (chunk.float() - self.flow_mean) / self.flow_std

    def from_flow(self, chunk: torch.Tensor) -> torch.Tensor:
        """Flow space ``[B, H, A]`` -> raw chunk."""
        return chunk.float() * self.flow_std + self.flow_mean

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        """Raw ``[B, S]`` -> ``(s - mean) / std``."""
        return (state.float() - self.state_mean) / self.state_std

    def context(self, latents: Latents, state: torch.Tensor) -> torch.Tensor:
        """Latents per camera and raw state ``[B, S]`` -> context ``[B, C]``."""
        return self.head.context(latents, self.normalize_state(state))

    def velocity(
        self, x_tau: torch.Tensor, tau: torch.Tensor, latents: Latents, state: torch.Tensor
    ) -> torch.Tensor:
        """Flow-space velocity ``[B, H, A]`` at ``x_tau [B, H, A], tau [B]``."""
        return self.velocity_from_context(x_tau, tau, self.context(latents, state), state)

    def velocity_from_context(
        self, x_tau: torch.Tensor, tau: torch.Tensor, ctx: torch.Tensor, state: torch.Tensor
    ) -> torch.Tensor:
        """As :meth:`velocity` with a precomputed context ``[B, C]``."""
        offset = self.state_offset(state)
        x_rel = x_tau.float() - (1.0 - tau.float())[:, None, None] * offset
        return self.head.velocity(x_rel, tau, ctx) - offset

    def forward(
        self,
        images: dict[str, torch.Tensor],
        state: torch.Tensor,
        x_rel: torch.Tensor,
        tau: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Training pass: uint8 images per camera, raw state ``[B, S]``, relative ``x_rel``.

        Returns the relative velocity ``[B, H, A]`` (target ``eps - A_rel'``) and the
        normalised auxiliary prediction ``[B, K_aux]`` (None without aux targets).
        """
        latents = {c: self.encoder(images[c], c) for c in self.cameras}
        ctx = self.context(latents, state)
        aux = self.head.aux(ctx) if self.head.aux is not None else None
        return self.head.velocity(x_rel, tau, ctx), aux


def euler_sample(
    net: DemoPolicyNet, latents: Latents, state: torch.Tensor, noise: torch.Tensor, steps: int
) -> torch.Tensor:
    """``steps`` Euler steps from ``noise [B, H, A]`` at tau = 1 to tau = 0; raw chunk."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    ctx = net.context(latents, state)
    x = noise.float()
    dt = 1.0 / steps
    for i in range(steps):
        tau = torch.full((x.shape[0],), 1.0 - i * dt, device=x.device)
        x = x - dt * net.velocity_from_context(x, tau, ctx, state)
    return net.from_flow(x)


class DemoPolicy:
    """The frozen demo policy behind the :class:`~frtc_train.policies.base.FrozenPolicy` protocol.

    Flow time: ``x_tau = tau * eps + (1 - tau) * A`` (tau = 1 noise); see the module docstring
    for the flow's action space.
    """

    name = "demo"

    def __init__(self, net: DemoPolicyNet) -> None:
        self.net = net.eval().requires_grad_(False)
        self.cameras = net.cameras
        self.chunk_size = net.config.chunk_size
        self.action_dim = net.config.action_dim
        self.state_dim = net.config.state_dim
        self.num_steps = net.config.num_steps
        self.frame_size = net.config.frame_size
        self.robot_type = net.config.robot_type
        self.fps = net.config.fps  # None: a checkpoint written before the rate was recorded
        self._identity: EncoderIdentity | None = None

    @property
    def device(self) -> torch.device:
        """Where the weights live."""
        return self.net.flow_std.device

    def to(self, device: torch.device | str) -> DemoPolicy:
        """Move the weights to ``device``."""
        self.net.to(device)
        return self

    def readout(self, latents: Latents) -> torch.Tensor:
        """The policy's readout of the latents (keypoints and pooled features) ``[B, F]``.

        Differentiable in ``latents`` (the weights are frozen): ``loss.readout`` trains through it.
        """
        return self.net.head.readout(latents)

    @torch.no_grad()
    def encode(self, images: dict[str, torch.Tensor]) -> Latents:
        """uint8 ``[B, H, W, 3]`` per camera -> float32 latents ``[B, T, D]`` per camera."""
        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise FrtcUserError(
                f"the demo policy needs camera '{missing[0]}' (it uses {', '.join(self.cameras)})"
            )
        return {c: self.net.encoder(images[c], c).float() for c in self.cameras}

    def encoder_identity(self) -> EncoderIdentity:
        """The identity of this policy's encoder (what ``cache-latents --encoder demo`` records)."""
        if self._identity is None:
            encoder = self.net.encoder
            self._identity = EncoderIdentity(
                name="demo", config=asdict(encoder.config), weights_sha256=encoder.weights_sha256()
            )
        return self._identity

    def velocity(
        self,
        x_tau: torch.Tensor,
        tau: torch.Tensor,
        latents: Latents,
        state: torch.Tensor,
        *,
        task: str | Sequence[str] | None = None,
    ) -> torch.Tensor:
        """``x_tau [B, H, A], tau [B], latents [B, T, D], state [B, S]`` -> ``v [B, H, A]``.

        Differentiable in ``latents`` and ``state`` (the weights are frozen). The demo
        policy has no language input: ``task`` is ignored.
        """
        del task
        return self.net.velocity(x_tau, tau, latents, state)

    @torch.no_grad()
    def sample(
        self,
        latents: Latents,
        state: torch.Tensor,
        noise: torch.Tensor,
        steps: int | None = None,
        *,
        task: str | Sequence[str] | None = None,
    ) -> torch.Tensor:
        """Euler-integrate ``noise [B, H, A]`` from tau = 1 to 0; raw chunk ``[B, H, A]``.

        ``task`` is ignored (no language input)."""
        del task
        return euler_sample(self.net, latents, state, noise, int(steps or self.num_steps))

    def to_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Raw chunk ``[B, H, A]`` -> flow space ``(A - mu) / sigma``."""
        return self.net.to_flow(chunk)

    def from_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Flow space ``[B, H, A]`` -> raw chunk."""
        return self.net.from_flow(chunk)

    def save(self, folder: str | Path) -> Path:
        """Write the checkpoint folder (see :func:`save_demo_policy`)."""
        return save_demo_policy(self.net, folder)


def save_demo_policy(net: DemoPolicyNet, folder: str | Path) -> Path:
    """Write ``config.json``, ``model.safetensors`` and ``stats.json`` to ``folder``."""
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    tensors = net.encoder.prefixed_state_dict()
    tensors.update(
        {HEAD_PREFIX + k: v.detach().cpu().contiguous() for k, v in net.head.state_dict().items()}
    )
    save_file(tensors, str(root / WEIGHTS_FILE))
    config = {"kind": KIND, "encoder": asdict(net.encoder.config), POLICY_KEY: asdict(net.config)}
    (root / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
    stats = {k: v.tolist() for k, v in net.stats().items()}
    (root / STATS_FILE).write_text(json.dumps(stats) + "\n")
    return root


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise FrtcUserError(
            f"{path} cannot be read as JSON ({err}): the checkpoint is corrupt"
        ) from err
    if not isinstance(data, dict):
        raise FrtcUserError(f"{path} must hold a JSON object: the checkpoint is corrupt")
    return data


def load_demo_policy_net(folder: str | Path) -> DemoPolicyNet:
    """Rebuild the trainable net from a checkpoint folder (bit-exact weights and stats), or
    from the run folder of its training (the ``model/`` export inside it)."""
    root = Path(folder)
    if not (root / CONFIG_FILE).is_file() and (root / "model" / CONFIG_FILE).is_file():
        root = root / "model"
    files = [root / CONFIG_FILE, root / WEIGHTS_FILE, root / STATS_FILE]
    if not all(f.is_file() for f in files):
        raise FrtcUserError(
            f"{root} is not a demo policy checkpoint (expected "
            f"{', '.join(f.name for f in files)}): pass the 'model' folder of a "
            "'frtc-train recipes/demo_policy.yaml' run"
        )
    config = _read_json(files[0])
    if config.get("kind") != KIND or POLICY_KEY not in config:
        raise FrtcUserError(
            f"{files[0]} is not a demo policy config (kind {config.get('kind')!r}); an "
            "encoder-only folder cannot act"
        )
    net = DemoPolicyNet(
        DemoEncoderConfig.from_json(config["encoder"]),
        DemoPolicyConfig.from_json(config[POLICY_KEY]),
    )
    stats = _read_json(files[2])
    missing = [k for k in STAT_NAMES if k not in stats]
    if missing:
        raise FrtcUserError(f"{files[2]} lacks '{missing[0]}': the checkpoint is incomplete")
    net.set_stats({k: torch.tensor(stats[k], dtype=torch.float32) for k in STAT_NAMES})
    try:
        tensors = load_file(str(files[1]))
    except (SafetensorError, OSError) as err:
        raise FrtcUserError(
            f"{files[1]} cannot be read ({err}): the checkpoint is corrupt"
        ) from err
    _load_part(net.encoder, tensors, PREFIX, files[1])
    _load_part(net.head, tensors, HEAD_PREFIX, files[1])
    return net


def _load_part(
    module: nn.Module, tensors: dict[str, torch.Tensor], prefix: str, path: Path
) -> None:
    own = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
    try:
        module.load_state_dict(own, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()[0].strip()
        raise FrtcUserError(f"{path} does not match its config.json ({prefix}*): {first}") from err


def load_demo_policy(folder: str | Path, device: str | torch.device = "cpu") -> DemoPolicy:
    """The frozen demo policy of a checkpoint folder on ``device``."""
    return DemoPolicy(load_demo_policy_net(folder)).to(device)


@register_policy("demo")
def build_demo_policy(checkpoint: Path, **options: Any) -> DemoPolicy:
    """Registry builder: ``checkpoint`` folder, option ``device`` (default cpu)."""
    device = options.pop("device", "cpu")
    if options:
        raise FrtcUserError(
            f"the demo policy takes only the 'device' option (got {', '.join(sorted(options))})"
        )
    return load_demo_policy(checkpoint, device)
