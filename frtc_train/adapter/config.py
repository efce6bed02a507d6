"""The adapter's typed configuration (saved as JSON in every adapter folder)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from frtc_data.cache.format import LatentCache
from frtc_data.encoders.identity import EncoderIdentity
from frtc_data.errors import FrtcUserError, did_you_mean
from frtc_train.adapter.rollforward import RollForward, build_rollforward


@dataclass
class CameraLayout:
    """One camera's latent layout: ``[T, D]`` tokens on a row-major ``gh x gw`` grid."""

    key: str  # camera key, e.g. "observation.images.front"
    grid: list[int]  # [gh, gw]
    dim: int  # latent width D

    @property
    def tokens(self) -> int:
        """T = gh * gw."""
        return int(self.grid[0] * self.grid[1])


@dataclass
class AdapterSettings:
    """The adapter's own choices (a recipe's ``adapter:`` section): roll-forward, widths, ablations.

    :class:`AdapterConfig` adds the shapes that come from the cache.
    """

    rollforward: dict[str, Any] = field(default_factory=lambda: {"mode": "delta"})  # mode+options
    hidden: int = 256  # OPM conditioning width C
    motion_dim: int = 128  # width of the temporal self-attention over committed actions
    motion_layers: int = 2  # self-attention layers
    motion_heads: int = 4  # attention heads (must divide motion_dim)
    synth_dim: int = 128  # width of the synthesis branch's latent projections
    fuse_blocks: int = 2  # residual 3x3 conv blocks on the conditioning feature
    scm_hidden: int = 256  # State Correction MLP width
    scm_layers: int = 3  # State Correction MLP depth (linear layers)
    scm: bool = True  # False: s_hat = roll-forward s~ (ablation)
    scm_context: bool = False  # True: the SCM also sees s[g], s~ (-) s[g] and a[h-1] - a[h-2]
    opm: bool = True  # False: z_hat = z_stale (ablation)


@dataclass(kw_only=True)
class AdapterConfig(AdapterSettings):
    """Shapes (from the cache), roll-forward and widths of a :class:`FutureRTCAdapter`."""

    cameras: list[CameraLayout]  # every camera the policy sees, in policy order
    state_dim: int  # S (raw state width)
    action_dim: int  # A (raw action width)
    d_max: int  # largest delay the adapter is trained for
    encoder: dict[str, Any] | None = None  # EncoderIdentity (JSON) of the latents it was trained on

    def __post_init__(self) -> None:
        self.cameras = [
            c if isinstance(c, CameraLayout) else CameraLayout(**c) for c in self.cameras
        ]
        if not self.cameras:
            raise FrtcUserError("adapter config: 'cameras' is empty; list at least one camera")
        for cam in self.cameras:
            if len(cam.grid) != 2 or min(cam.grid) < 1 or cam.dim < 1:
                raise FrtcUserError(f"adapter config: camera '{cam.key}' has a bad grid/dim")
        dims = {c.dim for c in self.cameras}
        if len(dims) != 1:
            raise FrtcUserError(
                f"adapter config: cameras have different latent widths {sorted(dims)}; the "
                "adapter shares its weights across cameras and needs one width"
            )
        for name in ("state_dim", "action_dim", "d_max", "hidden", "motion_dim", "synth_dim"):
            if int(getattr(self, name)) < 1:
                raise FrtcUserError(f"adapter config: {name} must be >= 1")
        if self.motion_dim % self.motion_heads:
            raise FrtcUserError(
                f"adapter config: motion_heads ({self.motion_heads}) must divide motion_dim "
                f"({self.motion_dim})"
            )
        if "mode" not in self.rollforward:
            raise FrtcUserError("adapter config: rollforward needs a 'mode'")
        self.build_rollforward()  # validate the dimension map now

    @property
    def dim(self) -> int:
        """The shared latent width D."""
        return self.cameras[0].dim

    @property
    def camera_keys(self) -> list[str]:
        """Camera keys in config order."""
        return [c.key for c in self.cameras]

    def build_rollforward(self) -> RollForward:
        """The declared roll-forward for this state/action layout."""
        options = {k: v for k, v in self.rollforward.items() if k != "mode"}
        return build_rollforward(
            self.rollforward["mode"], self.state_dim, self.action_dim, **options
        )

    def to_json(self) -> dict[str, Any]:
        """JSON-able dict."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> AdapterConfig:
        """Inverse of :meth:`to_json`; an unknown key names the nearest valid one."""
        names = {f.name for f in fields(cls)}
        for key in data:
            if key not in names:
                raise FrtcUserError(
                    f"adapter config: unknown key '{key}'{did_you_mean(key, names)}"
                )
        return cls(**data)

    @classmethod
    def for_cache(
        cls,
        cache: LatentCache,
        *,
        d_max: int,
        rollforward: dict[str, Any],
        cameras: list[str] | None = None,
        **options: Any,
    ) -> AdapterConfig:
        """A config whose shapes come from a latent cache's manifest."""
        keys = cameras or cache.cameras
        layouts = [
            CameraLayout(key=k, grid=list(cache.camera(k).grid), dim=cache.camera(k).dim)
            for k in keys
        ]
        m = cache.manifest
        return cls(
            cameras=layouts,
            state_dim=m.state_dim or int(cache.state.shape[1]),
            action_dim=m.action_dim or int(cache.action.shape[1]),
            d_max=d_max,
            rollforward=rollforward,
            encoder=m.encoder.to_json(),
            **options,
        )

    def encoder_identity(self) -> EncoderIdentity | None:
        """The encoder of the latents this adapter was trained on (None: not recorded)."""
        return EncoderIdentity.from_json(self.encoder) if self.encoder else None
