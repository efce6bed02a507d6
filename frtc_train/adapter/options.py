"""The sections of a ``kind: adapter`` recipe: data, adapter, loss, policy, eval, validate."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from frtc_data.errors import did_you_mean
from frtc_train.adapter.action_space import ACTION_SPACES
from frtc_train.adapter.config import AdapterSettings
from frtc_train.adapter.losses import LossWeights
from frtc_train.recipe.schema import HeldOutConfig
from frtc_train.recipe.typed import RecipeError, expand_home
from frtc_train.recipe.validate_section import ValidateConfig


@dataclass
class AdapterDataConfig:
    """Where the tuples come from (a latent cache) and how delays are drawn."""

    cache: str  # latent cache folder written by 'frtc-data cache-latents'
    d_max: int = 10  # largest delay d in control steps; every step draws d ~ U[1, d_max]
    chunk_size: int = 50  # H of the future chunk a[h..h+H-1] (the frozen policy's chunk size)
    cameras: list[str] | None = None  # camera keys or short names, policy order; None: cache's
    eval_episodes: int | list[int] = 1  # held-out episodes: a count (the last N) or indices
    action_space: str = (
        "auto"  # auto (from the dataset's robot_type) | absolute | delta | delta_pose
    )

    def __post_init__(self) -> None:
        self.cache = expand_home(self.cache)  # the resolved recipe.yaml holds it expanded
        if self.d_max < 1 or self.chunk_size < 1:
            raise RecipeError(
                f"data.d_max ({self.d_max}) and data.chunk_size ({self.chunk_size}) must be >= 1"
            )
        if self.d_max > self.chunk_size:
            raise RecipeError(
                f"data.d_max ({self.d_max}) is above data.chunk_size ({self.chunk_size}): a "
                "chunk must cover the delay it is computed during (d <= K <= H), so no runtime "
                f"could use such delays; set data.d_max <= {self.chunk_size}"
            )
        if isinstance(self.eval_episodes, int) and self.eval_episodes < 0:
            raise RecipeError(f"data.eval_episodes must be >= 0, got {self.eval_episodes}")
        spaces = ("auto", *ACTION_SPACES)
        if self.action_space not in spaces:  # caught here, not when the task is built
            raise RecipeError(
                f"data.action_space '{self.action_space}' is not one of {', '.join(spaces)}"
                f"{did_you_mean(str(self.action_space), spaces)}"
            )
        if self.cameras is not None and not self.cameras:  # [] used to mean every camera
            raise RecipeError(
                "data.cameras is empty: name the cameras the policy reads, or null for all of "
                "the cache's"
            )
        twice = [c for n, c in enumerate(self.cameras or []) if c in (self.cameras or [])[:n]]
        if twice:
            raise RecipeError(
                f"data.cameras lists '{twice[0]}' twice ({self.cameras}); name each camera once"
            )


@dataclass
class FrozenPolicyConfig:
    """The frozen policy whose one-step estimate L_policy compares (DESIGN.md "Losses")."""

    backend: str | None = None  # demo | smolvla | pi05; None: no policy (set loss.policy: 0)
    checkpoint: str | None = None  # local checkpoint folder of that backend
    options: dict[str, Any] = field(default_factory=dict)  # backend options (e.g. task, vlm)

    def __post_init__(self) -> None:
        if self.checkpoint:
            self.checkpoint = expand_home(self.checkpoint)
        if self.backend is not None and not self.checkpoint:
            raise RecipeError(f"policy.checkpoint is required for policy.backend {self.backend}")


@dataclass
class AdapterTaskOptions:
    """Top-level sections of a ``kind: adapter`` recipe."""

    data: AdapterDataConfig  # latent cache, d_max, chunk size, held-out split
    adapter: AdapterSettings = field(default_factory=AdapterSettings)  # roll-forward, widths
    loss: LossWeights = field(default_factory=LossWeights)  # term weights (0 switches off)
    policy: FrozenPolicyConfig = field(default_factory=FrozenPolicyConfig)  # for L_policy
    eval: HeldOutConfig = field(default_factory=HeldOutConfig)  # held-out evaluation
    validate: ValidateConfig | None = None  # closed-loop validation after training (optional)

    def __post_init__(self) -> None:
        if self.validate is not None and self.validate.enabled and not self.policy.checkpoint:
            raise RecipeError(
                "the validate: section runs the frozen policy in MuJoCo: set policy.backend and "
                "policy.checkpoint, or remove validate: (or set validate.enabled: false)"
            )
