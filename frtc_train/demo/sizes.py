"""The two demo sizes: ``full`` (the real demo, 30-60 min on 2 CPU cores) and ``quick`` (toy).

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
    gap: list[str] = field(default_factory=list)  # validate --analysis gap


FULL = DemoSize(
    name="full",
    episodes=400,
    image_size=(64, 64),
    workers=2,
    policy=[],  # recipes/demo_policy.yaml as shipped (10k steps)
    # 6000 steps: on push-slide the adapter's time to success drops from 5.29 to 4.57 s on the
    # states it and oracle solve (oracle 3.5), success unchanged; 1500 steps: 107 s (decision 56)
    adapter=[
        "train.steps=6000",
        "train.checkpoint_every=2000",
        "train.eval_every=2000",
        "train.num_workers=0",
    ],
    # 100 episodes per cell at d = 8, where the claims are checked (at 50 a 95 % interval is
    # about +-14 points); 50 at d = 2 and 4, which only show the trend (about 10 min less)
    validate=["--delays", "2", "4", "8", "--episodes", "50", "50", "100", "--execute", "8"],
    videos=3,
    # the regime checks are claims at d = 8 too: 100 episodes there (and for the delay-free
    # reference), 50 at d = 2 and 4
    misalignment=["--delays", "2", "4", "8", "--episodes", "50", "50", "100", "--execute", "8"],
    # where futurertc's time gap to oracle comes from, at the largest delay (about 100 s with the
    # robot and object rows; oracle's rows are validate's)
    gap=["--delays", "8", "--episodes", "100", "--execute", "8"],
)


def toy_policy(steps: int) -> list[str]:
    """demo_policy.yaml overrides for a toy policy trained ``steps`` steps (H = 8, 4x4 grid)."""
    return [
        f"train.steps={steps}", "train.batch_size=32", "train.log_every=20",
        f"train.checkpoint_every={steps}", f"train.eval_every={steps}", "optim.warmup_steps=10",
        "model.chunk_size=8", "model.image_size=[32,32]", "model.grid=[4,4]", "model.dim=16",
        "model.widths=[16,32]", "model.keypoints=8", "model.pooled=8", "model.context=64",
        "model.hidden=128", "model.depth=2", "data.eval_episodes=1", "eval.batches=1",
        "eval.batch_size=32",
    ]  # fmt: skip


def toy_adapter(steps: int) -> list[str]:
    """demo_adapter.yaml overrides for a toy adapter trained ``steps`` steps (d_max 4, H = 8)."""
    return [
        f"train.steps={steps}", "train.batch_size=16", "train.num_workers=0",
        "train.log_every=10", f"train.checkpoint_every={steps}", f"train.eval_every={steps}",
        "optim.warmup_steps=5", "data.d_max=4", "data.chunk_size=8", "data.eval_episodes=1",
        "adapter.hidden=32", "adapter.motion_dim=32", "adapter.synth_dim=16",
        "adapter.scm_hidden=32", "eval.batches=1", "eval.batch_size=16",
    ]  # fmt: skip


# Toy size: every stage runs, on 8 short episodes, in a few minutes on 2 busy cores. Chunk size
# H = 8 with K = 4 executed actions and d_max = 4 keeps naive_async's d + K <= H.
QUICK = DemoSize(
    name="quick",
    episodes=8,
    image_size=(48, 48),
    workers=1,
    policy=toy_policy(80),
    adapter=toy_adapter(40),
    validate=[
        "--delays", "2", "4", "--episodes", "2", "--execute", "4", "--max-seconds", "3",
    ],
    videos=1,
    misalignment=["--delays", "2", "4", "--episodes", "1", "--execute", "4", "--max-seconds", "3"],
    gap=["--delays", "4", "--episodes", "1", "--execute", "4", "--max-seconds", "3"],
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
