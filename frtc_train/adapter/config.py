"""The adapter's typed configuration (saved as JSON in every adapter folder)."""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, field, fields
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

    def __post_init__(self) -> None:
        """Refuse widths and depths no module can be built with (named, at recipe load)."""
        lowest = {"hidden": 2, "motion_dim": 1, "motion_layers": 1, "motion_heads": 1,
                  "synth_dim": 1, "fuse_blocks": 0, "scm_hidden": 1, "scm_layers": 1}  # fmt: skip
        for name, low in lowest.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise FrtcUserError(
                    f"adapter config: {name} must be a whole number >= {low}, got {value!r}"
                )
        if self.motion_dim % self.motion_heads:
            raise FrtcUserError(
                f"adapter config: motion_heads ({self.motion_heads}) must divide motion_dim "
                f"({self.motion_dim})"
            )


@dataclass(kw_only=True)
class AdapterConfig(AdapterSettings):
    """Shapes (from the cache), roll-forward and widths of a :class:`FutureRTCAdapter`."""

    cameras: list[CameraLayout]  # every camera the policy sees, in policy order
    state_dim: int  # S (raw state width)
    action_dim: int  # A (raw action width)
    d_max: int  # largest delay the adapter is trained for
    encoder: dict[str, Any] | None = None  # EncoderIdentity (JSON) of the latents it was trained on
    chunk_size: int | None = None  # H of the frozen policy it was trained with (None: not recorded)

    def __post_init__(self) -> None:
        self.cameras = [
            c if isinstance(c, CameraLayout) else CameraLayout(**c) for c in self.cameras
        ]
        if not self.cameras:
            raise FrtcUserError("adapter config: 'cameras' is empty; list at least one camera")
        for cam in self.cameras:
            sizes = [*cam.grid, cam.dim] if isinstance(cam.grid, list | tuple) else [None]
            whole = all(isinstance(n, int) and not isinstance(n, bool) for n in sizes)
            if len(sizes) != 3 or not whole or min(sizes) < 1:
                raise FrtcUserError(
                    f"adapter config: camera '{cam.key}' has grid {cam.grid!r} and dim "
                    f"{cam.dim!r}; a grid is two whole numbers [gh, gw] >= 1 and dim one >= 1"
                )
        keys = [c.key for c in self.cameras]
        twice = [k for i, k in enumerate(keys) if k in keys[:i]]
        if twice:
            raise FrtcUserError(
                f"adapter config: camera '{twice[0]}' is listed twice in 'cameras'; list each "
                "camera once"
            )
        _check_encoder(self.encoder)
        dims = {c.dim for c in self.cameras}
        if len(dims) != 1:
            raise FrtcUserError(
                f"adapter config: cameras have different latent widths {sorted(dims)}; the "
                "adapter shares its weights across cameras and needs one width"
            )
        for name in ("state_dim", "action_dim", "d_max"):
            if int(getattr(self, name)) < 1:
                raise FrtcUserError(f"adapter config: {name} must be >= 1")
        if self.chunk_size is not None and int(self.chunk_size) < 1:
            raise FrtcUserError("adapter config: chunk_size must be >= 1 (or null)")
        super().__post_init__()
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
        """Inverse of :meth:`to_json`; an unknown key names the nearest valid one, a missing
        or ill-typed one is named."""
        _check_keys("adapter config", data, cls)
        for i, camera in enumerate(data["cameras"]):
            if not isinstance(camera, dict):
                raise FrtcUserError(f"adapter config: cameras[{i}] is not a {{key, grid, dim}} map")
            _check_keys(f"adapter config: cameras[{i}]", camera, CameraLayout)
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


def _check_encoder(encoder: dict[str, Any] | None) -> None:
    """``encoder`` is None or an :class:`EncoderIdentity` in JSON (``name``, ``config``,
    ``weights_sha256``), so the runtime can compare it with a policy's encoder."""
    if encoder is None:
        return
    types = {"name": str, "config": dict, "weights_sha256": str}
    wrong = [k for k, t in types.items() if not isinstance(encoder.get(k, t()), t)]
    if not isinstance(encoder.get("name"), str) or wrong:
        raise FrtcUserError(
            f"adapter config: 'encoder' is {encoder!r}, not an encoder identity "
            "{name: str, config: map, weights_sha256: str}; export the adapter again "
            "(or set it to null when the encoder is unknown)"
        )


_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "int": (int,), "bool": (bool,), "str": (str,), "list[int]": (list,),
    "list[CameraLayout]": (list,), "dict[str, Any]": (dict,),
    "dict[str, Any] | None": (dict, type(None)), "int | None": (int, type(None)),
}  # fmt: skip


def _check_keys(where: str, data: dict[str, Any], schema: type) -> None:
    """``data`` has every required field of the dataclass ``schema``, no other key, and JSON
    values of the declared types (a bool is no int, a string no number)."""
    known = {f.name: f for f in fields(schema)}
    for key in data:
        if key not in known:
            raise FrtcUserError(
                f"{where}: unknown key '{key}'{did_you_mean(key, known)}; it may come from "
                "another frtc version: export the adapter again with this one"
            )
    for name, spec in known.items():
        required = spec.default is MISSING and spec.default_factory is MISSING
        if name not in data:
            if required:
                raise FrtcUserError(f"{where}: the required key '{name}' is missing")
            continue
        allowed = _JSON_TYPES.get(str(spec.type), (object,))
        value = data[name]
        wrong = not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed)
        if wrong:
            raise FrtcUserError(
                f"{where}: '{name}' is {value!r} ({type(value).__name__}), not {spec.type}"
            )
