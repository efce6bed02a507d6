"""The two demo sizes: ``full`` (the real demo, ~30 min on 2 CPU cores) and ``quick`` (toy).

A size is plain data: how many episodes to record, at what camera size, and the ``key=value``
overrides handed to the shipped recipes (``recipes/demo_policy.yaml``,
``recipes/demo_adapter.yaml``) and the options handed to ``frtc-train validate``. Everything that
is not overridden comes from the recipes themselves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from frtc_data.errors import FrtcUserError


@dataclass(frozen=True)
class DemoSize:
    """One demo size; every field ends up on a stage's command line."""

    name: str  # "full" or "quick"
    episodes: int  # teleop episodes recorded (record-sim --episodes)
    image_size: tuple[int, int]  # camera frames H, W (record-sim --size)
    workers: int  # processes for record-sim, convert and validate
    policy: list[str] = field(default_factory=list)  # demo_policy.yaml overrides
    adapter: list[str] = field(default_factory=list)  # demo_adapter.yaml overrides
    validate: list[str] = field(default_factory=list)  # frtc-train validate options
    videos: int = 0  # validate --videos: side-by-side mode videos of the first N initial states
    misalignment: list[str] = field(default_factory=list)  # validate --analysis misalignment


FULL = DemoSize(
    name="full",
    episodes=400,
    image_size=(64, 64),
    workers=2,
    policy=[],  # recipes/demo_policy.yaml as shipped (10k steps)
    adapter=["train.steps=1500", "train.num_workers=0"],
    # 100 episodes per cell: a claim at 50 has a 95 % interval of about +-14 points
    validate=["--delays", "2", "4", "8", "--episodes", "100", "--execute", "8"],
    videos=3,
    misalignment=["--delays", "2", "4", "8", "--episodes", "50", "--execute", "8"],
)

# Toy size: every stage runs, on 8 short episodes, in a few minutes on 2 busy cores. Chunk size
# H = 8 with K = 4 executed actions and d_max = 4 keeps naive_async's d + K <= H.
QUICK = DemoSize(
    name="quick",
    episodes=8,
    image_size=(48, 48),
    workers=1,
    policy=[
        "train.steps=80", "train.batch_size=32", "train.log_every=20",
        "train.checkpoint_every=80", "train.eval_every=80", "optim.warmup_steps=10",
        "model.chunk_size=8", "model.image_size=[32,32]", "model.grid=[4,4]", "model.dim=16",
        "model.widths=[16,32]", "model.keypoints=8", "model.pooled=8", "model.context=64",
        "model.hidden=128", "model.depth=2", "data.eval_episodes=1", "eval.batches=1",
        "eval.batch_size=32",
    ],
    adapter=[
        "train.steps=40", "train.batch_size=16", "train.num_workers=0", "train.log_every=10",
        "train.checkpoint_every=40", "train.eval_every=40", "optim.warmup_steps=5",
        "data.d_max=4", "data.chunk_size=8", "data.eval_episodes=1", "adapter.hidden=32",
        "adapter.motion_dim=32", "adapter.synth_dim=16", "adapter.scm_hidden=32",
        "eval.batches=1", "eval.batch_size=16",
    ],
    validate=[
        "--delays", "2", "4", "--episodes", "2", "--execute", "4", "--max-seconds", "3",
    ],
    videos=1,
    misalignment=["--delays", "2", "4", "--episodes", "1", "--execute", "4", "--max-seconds", "3"],
)  # fmt: skip

SIZES = {size.name: size for size in (FULL, QUICK)}


def get_size(name: str) -> DemoSize:
    """The size called ``name`` (``full`` or ``quick``)."""
    try:
        return SIZES[name]
    except KeyError:
        raise FrtcUserError(
            f"unknown demo size {name!r}; choose one of {', '.join(SIZES)}"
        ) from None
