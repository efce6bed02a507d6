"""Execution modes: which observation conditions the policy and which actions execute.

At a chunk boundary the loop captures the observation of step ``g``; the chunk takes over at
``h = g + d``. ``stale`` is the observation of step ``g``, ``true`` the observation of step
``h`` (from a forked simulation stepped through the committed actions: only an oracle has it),
``fresh`` the observation of a robot that stood still while it waited (``sync``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from frtc_data.errors import FrtcUserError, did_you_mean
from frtc_train.runtime.futurertc import ADAPTER_MODES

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

    @property
    def needs_oracle(self) -> bool:
        """The mode conditions on the execution-time observation."""
        return "true" in (self.observation, self.state)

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
        if name not in known:
            raise FrtcUserError(
                f"unknown mode '{name}'{did_you_mean(name, MODES)}; choose from {', '.join(MODES)}"
            )
        out.append(known[name])
    return out
