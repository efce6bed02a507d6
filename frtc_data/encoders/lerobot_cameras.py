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

A ``rename_map`` given at deployment (the encoder's and the policy's option, as
``lerobot-eval --rename_map`` / ``lerobot-rollout --rename_map`` take one: dataset key ->
checkpoint key) *replaces* the checkpoint's own map, as LeRobot 0.6.1 does: those scripts pass it
as the ``rename_observations_processor`` override and ``DataProcessorPipeline._instantiate_step``
merges ``{**saved_config, **override}``, so the saved ``rename_map`` is dropped whole. Its targets
are therefore the checkpoint's own camera keys; a camera it leaves out is read under that key
(LeRobot passes an unmapped key through). frtc feeds the cameras training fed and those the map
names.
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
from frtc_data.errors import FrtcUserError, did_you_mean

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
    rename: dict[str, str] = field(default_factory=dict)  # camera renames in effect
    given: bool = False  # the renames are a deployment rename_map, not the checkpoint's own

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


def camera_map(
    real: list[str], checkpoint: Path, rename_map: dict[str, str] | None = None
) -> CameraMap:
    """The :class:`CameraMap` of a checkpoint folder whose real cameras are ``real`` (in the
    policy's order; LeRobot's empty cameras excluded), under a deployment ``rename_map``
    (dataset key -> checkpoint key; None: the checkpoint's own map)."""
    own = camera_renames(checkpoint, real)
    trained = trained_cameras(checkpoint)
    fed = [p for p in real if trained is None or p in {own.get(k, k) for k in trained}]
    if not fed:  # statistics under keys nothing maps to the policy: read every camera
        fed = list(real)
    if rename_map is not None:
        return deployment_map(real, fed, checked_rename_map(rename_map, real, own))
    inverse = {policy: name for name, policy in own.items()}
    names = [inverse.get(p, p) for p in fed]
    clash = sorted({n for n in names if names.count(n) > 1 or (n in real and n not in fed)})
    if clash:
        raise FrtcUserError(
            f"checkpoint '{checkpoint}': its {PREPROCESSOR_FILE} renames the camera "
            f"'{clash[0]}' onto another of its cameras while '{clash[0]}' is one of them "
            "too: fix the rename_map of its rename_observations_processor step"
        )
    unfed = [p for p in real if p not in fed]
    return CameraMap(names, fed, unfed, {k: v for k, v in own.items() if v in fed})


def deployment_map(real: list[str], trained: list[str], rename_map: dict[str, str]) -> CameraMap:
    """The :class:`CameraMap` under a checked deployment ``rename_map`` (which replaces the
    checkpoint's own renames): the cameras training fed plus those the map names."""
    inverse = {policy: name for name, policy in rename_map.items()}
    fed = [p for p in real if p in trained or p in inverse]
    away = next((p for p in fed if p not in inverse and p in rename_map), None)
    if away is not None:
        raise FrtcUserError(
            f"rename_map renames '{away}' to '{rename_map[away]}', so no dataset camera feeds the "
            f"checkpoint's camera '{away}', which its training fed: map a dataset camera onto "
            f"'{away}' too"
        )
    names = [inverse.get(p, p) for p in fed]
    renamed = {k: v for k, v in rename_map.items() if k != v}
    unfed = [p for p in real if p not in fed]
    return CameraMap(names, fed, unfed, renamed, given=True)


def checked_rename_map(
    given: Any, real: list[str] | None = None, own: dict[str, str] | None = None
) -> dict[str, str]:
    """A deployment ``rename_map`` option as ``{dataset camera key: checkpoint camera key}``.

    Refused with one line: a value that is not a mapping of key names, a key that is not a
    camera key, two dataset cameras onto one, and (given the checkpoint's cameras ``real`` and
    ``own`` renames) a target the checkpoint does not read.
    """
    example = '{"observation.images.top": "observation.images.front"}'
    if not isinstance(given, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in given.items()
    ):
        raise FrtcUserError(
            f"rename_map must map dataset camera keys to the checkpoint's camera keys, got "
            f"{given!r}: give a mapping such as {example} (JSON in --option rename_map='...')"
        )
    bad = next((k for pair in given.items() for k in pair if not k.startswith(IMAGE_PREFIX)), None)
    if bad is not None:
        raise FrtcUserError(
            f"rename_map names '{bad}', which is not a camera key: name cameras by their full "
            f"keys (observation.images.<name>), e.g. {example}"
        )
    doubled = onto_one_camera(given)
    if doubled is not None:
        raise FrtcUserError(
            f"rename_map sends both {doubled[1]} to the camera '{doubled[0]}': map one dataset "
            "camera onto each camera of the checkpoint"
        )
    for source, target in given.items():
        if real is not None and target not in real:
            raise FrtcUserError(unread_target(source, target, real, own or {}))
    return dict(given)


def unread_target(source: str, target: str, real: list[str], own: dict[str, str]) -> str:
    """Why a deployment rename onto ``target`` is refused: the checkpoint reads no such camera
    (or reads it under another key through its own map, which a deployment map replaces)."""
    if target in own:
        return (
            f"rename_map sends '{source}' to '{target}', which this checkpoint reads as "
            f"'{own[target]}' through its own rename_map; a rename_map given at deployment "
            f"replaces the checkpoint's own (as in LeRobot): map '{source}' onto '{own[target]}'"
        )
    return (
        f"rename_map sends '{source}' to '{target}', which this checkpoint does not read"
        f"{did_you_mean(target, real)}; its cameras are {', '.join(real)}"
    )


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
    doubled = onto_one_camera(onto)
    if doubled is not None:
        raise FrtcUserError(
            f"checkpoint '{checkpoint}': its {PREPROCESSOR_FILE} renames both {doubled[1]} to "
            f"the camera '{doubled[0]}'; one dataset camera per policy camera"
        )
    return onto


def onto_one_camera(rename: dict[str, str]) -> tuple[str, str] | None:
    """``(camera, "'a' and 'b'")`` for the first camera that two keys of ``rename`` are renamed
    onto, or None."""
    targets = list(rename.values())
    twice = next((v for v in targets if targets.count(v) > 1), None)
    if twice is None:
        return None
    return twice, " and ".join(repr(k) for k in sorted(k for k, v in rename.items() if v == twice))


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


def rename_override(checkpoint: Path, rename_map: dict[str, str] | None) -> dict[str, Any]:
    """The preprocessor override that gives the checkpoint's rename step a deployment
    ``rename_map``, as ``lerobot-eval`` passes it (empty without a map or a rename step)."""
    if rename_map is None or preprocessor_step(checkpoint, RENAME_STEP) is None:
        return {}
    return {RENAME_STEP: {"rename_map": dict(rename_map)}}
