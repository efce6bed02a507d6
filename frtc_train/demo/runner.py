"""Run a list of stages in order, reusing finished ones, with a progress line per stage."""

from __future__ import annotations

import importlib.util
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from frtc_data.errors import FrtcUserError
from frtc_train.demo.reuse import (
    Decision,
    finish_marker,
    marker_path,
    plan,
    read_marker,
    start_marker,
)
from frtc_train.demo.stage import Stage


@dataclass
class StageResult:
    """How one stage went; ``status`` is ``reused``, ``ran``, ``resumed`` or ``failed``."""

    name: str
    title: str
    status: str
    seconds: float  # wall time of the execution that produced the output (reused: that run's)
    reason: str


INTERRUPTED = 130  # the exit status of a verb stopped by Ctrl-C


class StageFailedError(FrtcUserError):
    """A stage could not run or failed; earlier stages stay finished and are reused next time."""


def run_stages(
    stages: Sequence[Stage],
    root: Path,
    rerun: Sequence[str] = (),
    out: TextIO | None = None,
) -> list[StageResult]:
    """Run ``stages`` under ``root``; raises :class:`StageFailedError` when one fails."""
    stream = out or sys.stdout
    check_rerun(stages, rerun)
    decisions = plan(stages, root, rerun)
    results: list[StageResult] = []
    for number, (stage, decision) in enumerate(zip(stages, decisions, strict=True), start=1):
        tag = f"[{number}/{len(stages)}] {stage.title}"
        if decision.action == "reuse":
            seconds = decision.marker.seconds if decision.marker else 0.0
            _say(stream, f"{tag}: reused ({decision.reason}; took {_duration(seconds)})")
            results.append(StageResult(stage.name, stage.title, "reused", seconds, decision.reason))
            continue
        _say(stream, f"{tag}: {_verb(decision)} ({decision.reason})\n    $ {stage.command}")
        try:
            seconds = _execute(stage, root, decision)
        except KeyboardInterrupt:
            _say(stream, f"{tag}: interrupted")
            raise
        except StageFailedError as err:
            _say(stream, f"{tag}: FAILED")
            results.append(StageResult(stage.name, stage.title, "failed", 0.0, str(err)))
            raise StageFailedError(f"{err} ({_after(results)})") from None
        status = "resumed" if decision.action == "resume" else "ran"
        _say(stream, f"{tag}: done in {_duration(seconds)}")
        results.append(StageResult(stage.name, stage.title, status, seconds, decision.reason))
    return results


def check_rerun(stages: Sequence[Stage], rerun: Sequence[str]) -> None:
    """Refuse a ``--rerun`` name that is not one of ``stages`` (the env demo has no
    ``convert`` or ``gap``)."""
    names = [s.name for s in stages]
    unknown = [n for n in rerun if n not in names]
    if unknown:
        raise FrtcUserError(f"unknown stage {unknown[0]!r} in --rerun; stages: {', '.join(names)}")


def _execute(stage: Stage, root: Path, decision: Decision) -> float:
    """Run one stage (after cleaning its old outputs unless resuming); its wall time."""
    missing = [m for m in stage.requires if importlib.util.find_spec(m) is None]
    if missing:
        raise StageFailedError(
            f"stage '{stage.name}' ({stage.title}) is not available in this checkout: "
            f"module {missing[0]} is missing"
        )
    if decision.action == "run":
        # the old marker goes first: a run stopped while cleaning must not leave a "done"
        # marker over half-deleted outputs (nor a "running" one that would resume there)
        marker_path(root, stage.name).unlink(missing_ok=True)
        for path in stage.clean:
            _remove(path, root)
    upstream = {}
    for name in stage.upstream:
        marker = read_marker(root, name)
        assert marker is not None, f"upstream stage {name} has no marker"
        upstream[name] = marker.run_id
    marker = start_marker(root, stage, upstream)
    started = time.perf_counter()
    status = stage.run()
    if status == INTERRUPTED:  # an in-process verb caught Ctrl-C: the demo was interrupted
        raise KeyboardInterrupt
    if status != 0:
        # a resumed stage fails on what the interrupted run left (a checkpoint edited or
        # removed by hand): the way out is the demo's, not the verb's "another output_dir"
        fresh = (
            f"; it was resuming an interrupted run: --rerun {stage.name} runs it afresh"
            if decision.action == "resume"
            else ""
        )
        raise StageFailedError(
            f"stage '{stage.name}' ({stage.title}) exited with status {status}{fresh}; "
            f"its command was: {stage.command}"
        )
    absent = [p for p in stage.outputs if not p.exists()]
    if absent:
        raise StageFailedError(f"stage '{stage.name}' finished but did not write {absent[0]}")
    finish_marker(root, marker, stage.outputs)
    return time.perf_counter() - started


def _remove(path: Path, root: Path) -> None:
    """Delete a stage output, refusing anything outside the pipeline's folder."""
    resolved, base = path.resolve(), root.resolve()
    if resolved == base or base not in resolved.parents:
        raise StageFailedError(f"refusing to delete {path}: it is not inside {root}")
    try:
        if resolved.is_dir():
            shutil.rmtree(resolved)
        elif resolved.exists():
            resolved.unlink()
    except OSError as err:  # a read-only folder in it, a file that is not the user's
        raise StageFailedError(
            f"cannot delete the old {path} to run its stage again ({err.strerror}): make "
            "it writable or delete it yourself, then run again"
        ) from None


def _verb(decision: Decision) -> str:
    return "resuming" if decision.action == "resume" else "running"


def _after(results: list[StageResult]) -> str:
    done = [r.name for r in results if r.status != "failed"]
    if not done:
        return "nothing was finished"
    return f"finished stages ({', '.join(done)}) are reused when you run again"


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min"


def _say(stream: TextIO, line: str) -> None:
    print(line, file=stream, flush=True)
