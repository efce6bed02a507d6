"""The demo's scenes: which built-in scene it records, and what that changes in the recipes.

``push-slide`` (the default) is the scene in FutureRTC's regime: relative joint actions, so a
chunk planned from a stale observation replays motion that already happened, and a puck that
slides on after a push, so the image carries what goes stale; the steady operator records it
(decisions 55 and 56). ``push-relative`` is the same with the puck stopping where it is let go,
recorded by the human-like operator. ``push`` is the control case with absolute targets, where
stale observations barely hurt (``docs/demo.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from frtc_data.sim.scenes import SceneVariant, scene_variant


@dataclass(frozen=True)
class DemoScene:
    """A built-in scene and the recipe overrides it needs (on top of the size's)."""

    variant: SceneVariant
    record: list[str] = field(default_factory=list)  # extra record-sim arguments
    policy: list[str] = field(default_factory=list)  # demo_policy.yaml overrides
    adapter: list[str] = field(default_factory=list)  # demo_adapter.yaml overrides

    @property
    def name(self) -> str:
        return self.variant.name


# the actions already are relative to the joints: the policy models them as they are; 10k steps:
# delay-free sync 93 %, and the adapter reaches the oracle (6k: sync 86-90 %, futurertc 8 points
# below oracle; decision 50); no puck target: with it the policy reads the arm from the state
# and a stale image stops costing (docs/demo.md, "The puck target"; decision 41)
PUSH_RELATIVE_POLICY = [
    "model.relative=false", "train.steps=10000", "train.checkpoint_every=2500",
    "train.eval_every=2500", "data.aux=[goal]",
]  # fmt: skip
# the committed actions are relative targets: roll the state forward by their sum times the
# servo gain fitted on the training tuples
PUSH_RELATIVE_ADAPTER = ["adapter.rollforward.mode=delta", "adapter.rollforward.gain=auto"]

DEMO_SCENES = {
    "push": DemoScene(scene_variant("push")),
    "push-relative": DemoScene(
        scene_variant("push-relative"),
        policy=PUSH_RELATIVE_POLICY, adapter=PUSH_RELATIVE_ADAPTER,
    ),
    "push-slide": DemoScene(
        scene_variant("push-slide"),
        # the steady operator: its next half second is a function of what is seen now, which
        # a sliding puck needs for chunk tails to forecast (decision 55)
        record=["--operator", "steady"],
        policy=PUSH_RELATIVE_POLICY, adapter=PUSH_RELATIVE_ADAPTER,
    ),
}  # fmt: skip
DEFAULT_DEMO_SCENE = "push-slide"


def get_demo_scene(name: str) -> DemoScene:
    """The demo scene called ``name`` (an unknown one says the nearest)."""
    scene_variant(name)  # the error names the built-in scenes
    return DEMO_SCENES[name]
