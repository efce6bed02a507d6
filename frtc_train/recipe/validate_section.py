"""The optional ``validate:`` section of a ``kind: adapter`` recipe: validate after training.

Its keys are the options of ``frtc-train validate`` (``docs/validation.md``); when the section is
present (and ``enabled``), rank 0 runs the validation on the exported adapter once training has
finished, writing into ``output`` (default: ``validation/`` in the run folder).

:class:`ValidateConfig`'s defaults are the validation's defaults, the one place they are set:
``frtc-train validate``'s options and :class:`frtc_train.simeval.validation.ValidationSettings`
read them from here, and every simulated evaluation uses :data:`EVALUATION_SEED` and
:data:`EPISODE_SECONDS`, and the modes' parameters are :data:`JPEG_QUALITY`, :data:`TE_DECAY`
and :data:`RTC_BETA`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from frtc_train.recipe.typed import RecipeError, expand_home

ANALYSES = ("misalignment", "gap")
EVALUATION_SEED = 12345  # scene seed of every simulated evaluation (record-sim trains on seed 0)
EPISODE_SECONDS = 15.0  # episode time-out in simulated seconds (the teleop recorder's too)
JPEG_QUALITY = 90  # the policy observes through a JPEG round trip, as the recordings store frames
TE_DECAY = 0.01  # temporal-ensembling weight decay m (ACT's default)
RTC_BETA = 5.0  # real-time chunking guidance-weight clip (Black et al.'s default)


@dataclass
class ValidateConfig:
    """``frtc-train validate`` options; the frozen policy is the recipe's ``policy`` section."""

    enabled: bool = True  # false keeps the section but skips the validation
    delays: list[int] = field(default_factory=lambda: [2, 4, 6, 8])  # inference delays d (steps)
    episodes: int = 50  # episodes per mode and delay
    modes: list[str] | None = None  # execution modes; None: all (see frtc-train validate --help)
    analysis: str | None = None  # "misalignment": the stale/true obs x state table; "gap": the
    # adapter's gap to the oracle by input (validate --analysis)
    compare: dict[str, str] = field(default_factory=dict)  # label -> another adapter folder
    workers: int = 1  # parallel rollout processes
    batch: int = 16  # episodes of one (mode, delay) run side by side, one policy call per chunk
    execute: int = 8  # actions K executed per chunk
    seed: int = EVALUATION_SEED  # scene seed (every mode sees the same initial states)
    max_seconds: float = EPISODE_SECONDS  # episode time-out, simulated seconds
    output: str | None = None  # results folder; None: <output_dir>/validation
    scene: str | None = None  # built-in scene; None: the policy's training scene
    env: str | None = None  # an env by name instead of the built-in scene (validate --env), e.g.
    # metaworld:push-v3 for an adapter trained on that env's dataset
    task: str | None = None  # instruction sent with every chunk (validate --task); None: the
    # env's own (LeRobot's task description), in the built-in scene its preset's task
    videos: int = 0  # side-by-side mode videos of the first N initial states (largest delay)

    def __post_init__(self) -> None:
        if self.output is not None:
            self.output = expand_home(self.output)
        self.compare = {label: expand_home(path) for label, path in self.compare.items()}
        if not self.delays or any(d < 0 for d in self.delays):
            raise RecipeError(f"validate.delays must be delays >= 0, got {self.delays}")
        for name, values in (("delays", self.delays), ("modes", self.modes or [])):
            twice = [v for n, v in enumerate(values) if v in values[:n]]
            if twice:  # validate refuses it too, but only after training has finished
                raise RecipeError(
                    f"validate.{name} lists {twice[0]!r} twice ({values}); give each once"
                )
        if self.env is not None and self.scene is not None:
            raise RecipeError(
                f"validate.scene ({self.scene!r}) is a built-in scene and validate.env "
                f"({self.env!r}) an env by name; set one of them"
            )
        if self.videos < 0:
            raise RecipeError(f"validate.videos must be >= 0, got {self.videos}")
        for name in ("episodes", "workers", "batch", "execute"):
            if getattr(self, name) < 1:
                raise RecipeError(f"validate.{name} must be >= 1, got {getattr(self, name)}")
        if self.max_seconds <= 0:
            raise RecipeError(f"validate.max_seconds must be > 0, got {self.max_seconds}")
        if self.analysis is not None and self.analysis not in ANALYSES:
            raise RecipeError(
                f"validate.analysis must be one of {', '.join(ANALYSES)} or null, "
                f"got {self.analysis!r}"
            )
