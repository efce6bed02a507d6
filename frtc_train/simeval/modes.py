"""Execution modes: which observation conditions the policy and which actions execute.

At a chunk boundary the loop captures the observation of step ``g``; the chunk takes over at
``h = g + d``. ``stale`` is the observation of step ``g``, ``true`` the observation of step
``h`` (from a forked simulation stepped through the committed actions: only an oracle has it),
``fresh`` the observation of a robot that stood still while it waited (``sync``).
The gap analysis' modes (``futurertc/true_state``, ``futurertc/true_<camera>``,
``futurertc/true_robot_<camera>``, ...) run
``futurertc`` with some of the adapter's predictions replaced by the oracle's true inputs
(:mod:`frtc_train.runtime.reveal`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from frtc_data.errors import FrtcUserError, did_you_mean
from frtc_train.runtime.modes import ADAPTER_MODES, MIXED_PARTS

Source = Literal["stale", "true", "fresh"]


@dataclass(frozen=True)
class ExecMode:
    """How one mode runs (see the table in docs/validation.md)."""

    name: str
    runtime: str  # FutureRTCRuntime mode that conditions and aligns the chunk
    observation: Source  # which frame's images the policy sees
    state: Source  # which step's state the policy sees
    stall: bool = False  # the robot holds still for d steps per chunk (sync)
    ensemble: bool = False  # temporal ensembling of overlapping chunks (te)
    predicts: bool = False  # report latent/state error of its conditioning against the oracle
    adapter: str = ""  # which adapter serves it: "" the main one, else a --compare label
    reveal: str = ""  # gap analysis: "state", "obs", "noise", "camera:NAME", "robot:NAME" or
    # "objects:NAME" (see GAP_PREFIX)

    @property
    def needs_oracle(self) -> bool:
        """The mode conditions on the execution-time observation (or reveals some of it)."""
        return "true" in (self.observation, self.state) or bool(self.reveal)

    @property
    def needs_adapter(self) -> bool:
        """The mode runs the exported adapter."""
        return self.runtime in ADAPTER_MODES

    @property
    def needs_adapter_folder(self) -> bool:
        """The mode needs an adapter checkpoint: it runs it, or (``vlash``) its roll-forward."""
        return self.needs_adapter or self.runtime == "vlash"


MODES: dict[str, ExecMode] = {
    m.name: m
    for m in (
        ExecMode("sync", "stale", "fresh", "fresh", stall=True),
        ExecMode("naive_async", "naive_async", "stale", "stale"),
        ExecMode("stale", "stale", "stale", "stale", predicts=True),
        ExecMode("vlash", "vlash", "stale", "stale", predicts=True),
        ExecMode("scm", "scm", "stale", "stale", predicts=True),
        ExecMode("futurertc", "futurertc", "stale", "stale", predicts=True),
        ExecMode("oracle", "stale", "true", "true"),
        ExecMode("te", "naive_async", "stale", "stale", ensemble=True),
        ExecMode("rtc", "rtc", "stale", "stale"),
        ExecMode("futurertc_rtc", "futurertc_rtc", "stale", "stale", predicts=True),
    )
}
DEFAULT_MODES = tuple(MODES)
# the modes side by side in the videos (validate --video-modes)
DEFAULT_VIDEO_MODES = ("sync", "naive_async", "vlash", "futurertc", "futurertc_rtc", "oracle")


def misalignment_modes() -> dict[str, ExecMode]:
    """The paper's misalignment analysis: {stale, true} observation x {stale, true} state,
    executing ``A[0:K]`` or ``A[d:d+K]`` (eight modes)."""
    out = {}
    for execute, runtime in (("A[0:K]", "stale"), ("A[d:d+K]", "naive_async")):
        for obs in ("stale", "true"):
            for state in ("stale", "true"):
                name = f"{obs}_obs/{state}_state/{execute}"
                # the stale pair with A[0:K] is the mode stale, scored as stale is
                scored = name == "stale_obs/stale_state/A[0:K]"
                out[name] = ExecMode(name, runtime, obs, state, predicts=scored)
    return out


GAP_PREFIX = "futurertc/"
GAP_REVEALS = {"true_state": "state", "true_obs": "obs", "matched_noise": "noise"}


def camera_name(key: str) -> str:
    """A camera's name in gap mode names: ``observation.images.wrist`` -> ``wrist``."""
    return key.rsplit(".", 1)[-1]


def gap_mode(name: str) -> ExecMode | None:
    """``futurertc/true_state``, ``futurertc/true_obs``, ``futurertc/matched_noise`` or
    ``futurertc/true_<camera>`` (any camera: checked against the latents when it runs); None
    for any other name."""
    if not name.startswith(GAP_PREFIX):
        return None
    what = name[len(GAP_PREFIX) :]
    reveal = GAP_REVEALS.get(what)
    for part in MIXED_PARTS:  # true_robot_<camera>, true_objects_<camera>
        prefix = f"true_{part}_"
        if reveal is None and what.startswith(prefix) and len(what) > len(prefix):
            reveal = f"{part}:{what[len(prefix) :]}"
    if reveal is None and what.startswith("true_") and len(what) > len("true_"):
        reveal = f"camera:{what[len('true_') :]}"
    if reveal is None:
        return None
    return ExecMode(name, "futurertc", "stale", "stale", predicts=True, reveal=reveal)


def gap_modes(camera_keys: Sequence[str], mixed: bool = False) -> list[str]:
    """The gap analysis for an adapter with these cameras: the true state, every camera's true
    latent (one camera at a time when there are several), all of them, and the matched-noise
    control; with ``mixed`` (an environment that renders robot and objects apart,
    :class:`frtc_train.simeval.environment.MixedRendering`) also each camera with only the
    robot, then only the objects, at the handoff."""
    cameras = []
    for name in (camera_name(k) for k in camera_keys):
        cameras += [f"true_{name}"] if len(camera_keys) > 1 else []
        cameras += [f"true_{part}_{name}" for part in MIXED_PARTS] if mixed else []
    return [GAP_PREFIX + n for n in ("true_state", *cameras, "true_obs", "matched_noise")]


def compared_modes(label: str) -> dict[str, ExecMode]:
    """``futurertc[label]``, ``scm[label]``, ``futurertc_rtc[label]``: those modes served by
    another adapter."""
    return {
        f"{m}[{label}]": ExecMode(
            f"{m}[{label}]", m, "stale", "stale", predicts=True, adapter=label
        )
        for m in ADAPTER_MODES
    }


def resolve_modes(names: list[str], labels: tuple[str, ...] = ()) -> list[ExecMode]:
    """Modes by name, in the given order; an unknown name says the nearest valid one.

    ``labels`` name the extra adapters that ``futurertc[label]`` / ``scm[label]`` may use.
    """
    known = {**MODES, **misalignment_modes()}
    for label in labels:
        known.update(compared_modes(label))
    out = []
    for name in names:
        mode = known.get(name) or gap_mode(name)
        base, bracket, label = name.partition("[")
        if mode is None and bracket and base in ADAPTER_MODES and label.endswith("]"):
            given = f" (the labels given are {', '.join(labels)})" if labels else ""
            raise FrtcUserError(
                f"mode {name} runs the adapter labelled '{label[:-1]}', which no --compare "
                f"names{given}: pass --compare {label[:-1]}=DIR"
            )
        if mode is None:
            hint = did_you_mean(name, [*known, *(GAP_PREFIX + n for n in GAP_REVEALS)])
            raise FrtcUserError(
                f"unknown mode '{name}'{hint}; choose from {', '.join(MODES)} (or --analysis "
                "misalignment / gap)"
            )
        out.append(mode)
    return out
