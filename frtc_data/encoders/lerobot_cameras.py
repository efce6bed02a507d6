"""Which cameras a LeRobot checkpoint reads, and under which names frtc hands them over.

A LeRobot fine-tune can read its dataset's cameras under other names: ``lerobot-train
--rename_map`` saves a ``rename_observations_processor`` step in the checkpoint's preprocessor
(dataset key -> policy key), as when SmolVLA's base model, whose cameras are ``camera1`` to
``camera3``, is fine-tuned on a dataset's ``front`` and ``wrist``. The normaliser of such a
checkpoint keeps the training dataset's statistics under the dataset's own keys, so the
checkpoint also says which of its cameras training fed: LeRobot fills the others as missing
cameras (the images it has first, then masked blanks). frtc names each camera as the dataset
does and feeds exactly the cameras training fed. A checkpoint without camera statistics (one
saved by hand, or with image statistics left out) reads every camera it declares.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from frtc_data.encoders.lerobot_checkpoint import (
    PREPROCESSOR_FILE,
    preprocessor_step,
    processor_setting,
)
from frtc_data.errors import FrtcUserError

RENAME_STEP = "rename_observations_processor"  # LeRobot's registry name of the rename step
NORMALIZER_STEP = "normalizer_processor"
IMAGE_PREFIX = "observation.image"  # observation.images.<name> and LeRobot's observation.image


@dataclass(frozen=True)
class CameraMap:
    """The cameras a checkpoint reads: frtc's names, the policy's keys, the unfed ones.

    ``names[i]`` (the dataset's key) feeds the policy's ``policy_keys[i]``, in the policy's
    order; ``unfed`` are real policy cameras training never fed (filled as missing cameras).
    """

    names: list[str]
    policy_keys: list[str]
    unfed: list[str] = field(default_factory=list)
    rename: dict[str, str] = field(default_factory=dict)  # the checkpoint's camera renames

    def policy_key(self, name: str) -> str:
        """The policy's key of the camera frtc calls ``name`` (``name`` if not renamed)."""
        return self.policy_keys[self.names.index(name)] if name in self.names else name

    def identity(self) -> dict[str, Any]:
        """What a latent cache records of the mapping (empty when nothing is renamed or unfed,
        so a cache written before renames were read keeps its identity)."""
        out: dict[str, Any] = {}
        if self.rename:
            out["camera_rename"] = dict(sorted(self.rename.items()))
        if self.unfed:
            out["unfed_cameras"] = list(self.unfed)
        return out


def camera_map(real: list[str], checkpoint: Path) -> CameraMap:
    """The :class:`CameraMap` of a checkpoint folder whose real cameras are ``real`` (in the
    policy's order; LeRobot's empty cameras excluded)."""
    rename = camera_renames(checkpoint, real)
    inverse = {policy: name for name, policy in rename.items()}
    trained = trained_cameras(checkpoint)
    fed = [p for p in real if trained is None or p in {rename.get(k, k) for k in trained}]
    if not fed:  # statistics under keys nothing maps to the policy: read every camera
        fed = list(real)
    names = [inverse.get(p, p) for p in fed]
    clash = sorted({n for n in names if names.count(n) > 1 or (n in real and n not in fed)})
    if clash:
        raise FrtcUserError(
            f"checkpoint '{checkpoint}': its {PREPROCESSOR_FILE} renames the camera "
            f"'{clash[0]}' onto another of its cameras while '{clash[0]}' is one of them "
            "too: fix the rename_map of its rename_observations_processor step"
        )
    unfed = [p for p in real if p not in fed]
    return CameraMap(names, fed, unfed, {k: v for k, v in rename.items() if v in fed})


def camera_renames(checkpoint: Path, real: list[str]) -> dict[str, str]:
    """The preprocessor's renames onto the policy's cameras ``real``: dataset key -> policy
    key (renames of other keys, such as the state, are left to LeRobot's own step)."""
    given = processor_setting(checkpoint, RENAME_STEP, "rename_map")
    if not given:
        return {}
    if not isinstance(given, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in given.items()
    ):
        raise FrtcUserError(
            f"checkpoint '{checkpoint}': the rename_map of its {PREPROCESSOR_FILE} is not a "
            f"mapping of key names ({given!r}); re-save the checkpoint with LeRobot 0.6.1"
        )
    onto = {k: v for k, v in given.items() if v in real}
    targets = list(onto.values())
    twice = next((v for v in targets if targets.count(v) > 1), None)
    if twice is not None:
        sources = sorted(k for k, v in onto.items() if v == twice)
        raise FrtcUserError(
            f"checkpoint '{checkpoint}': its {PREPROCESSOR_FILE} renames both "
            f"{' and '.join(repr(s) for s in sources)} to the camera '{twice}'; one dataset "
            "camera per policy camera"
        )
    return onto


def trained_cameras(checkpoint: Path) -> set[str] | None:
    """The image keys the normaliser holds statistics of (the training dataset's cameras),
    or None when it holds none (nothing to say which cameras training fed)."""
    from safetensors import safe_open

    step = preprocessor_step(checkpoint, NORMALIZER_STEP)
    state_file = step.get("state_file") if step else None
    if not state_file or not (checkpoint / state_file).is_file():
        return None
    with safe_open(str(checkpoint / state_file), framework="pt") as handle:
        keys = {k.rsplit(".", 1)[0] for k in handle.keys() if "." in k}  # noqa: SIM118
    cameras = {k for k in keys if k.startswith(IMAGE_PREFIX)}
    return cameras or None
