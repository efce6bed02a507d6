"""Stage markers and the reuse decision: which stages of a pipeline can be skipped.

Every stage writes ``ROOT/stages/<name>.json`` (a *marker*) holding the fingerprint of its
settings, a fresh ``run_id`` per execution, the ``run_id`` of each upstream stage it consumed
and the sha256 of each output file it wrote (of an output folder, its listing). A stage is
**finished** when its marker says ``done``, its fingerprint equals the one its current settings
give, the upstream run ids it recorded are those of the upstream stages as they stand, and its
outputs exist unchanged. Anything else reruns it, and a stage that reruns gets a new run id, so
every stage downstream of it reruns too.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
import uuid
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from frtc_data.errors import FrtcUserError
from frtc_train.demo.stage import Stage

MARKER_DIR = "stages"
MARKER_VERSION = 1
Action = Literal["reuse", "resume", "run"]


def fingerprint(name: str, config: dict[str, Any]) -> str:
    """``sha256:<hex>`` of a stage's name and JSON-able settings (key order does not matter)."""
    text = json.dumps({"stage": name, "config": config}, sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


@dataclass
class Marker:
    """The record a stage leaves behind (``ROOT/stages/<name>.json``)."""

    stage: str  # stage name
    fingerprint: str  # fingerprint(name, config) of the settings it ran with
    run_id: str  # unique per execution; downstream markers refer to it
    upstream_runs: dict[str, str]  # upstream stage name -> the run_id it consumed
    status: Literal["running", "done"]  # "running" until the stage returned successfully
    config: dict[str, Any] = field(default_factory=dict)  # the settings, for people to read
    started: float = 0.0  # Unix time the execution started
    seconds: float = 0.0  # wall time of the execution (0 while running)
    outputs: dict[str, str] = field(default_factory=dict)  # output path -> sha256 when done
    version: int = MARKER_VERSION


def marker_path(root: Path, name: str) -> Path:
    """Where stage ``name`` of the pipeline in ``root`` keeps its marker."""
    return root / MARKER_DIR / f"{name}.json"


def read_marker(root: Path, name: str) -> Marker | None:
    """The marker of ``name``, or None when absent, unreadable or of another version."""
    path = marker_path(root, name)
    try:
        data = json.loads(path.read_text())
        marker = Marker(**data)
    except (OSError, ValueError, TypeError):
        return None
    return marker if marker.version == MARKER_VERSION else None


def write_marker(root: Path, marker: Marker) -> None:
    """Write ``marker`` atomically (temp file + rename)."""
    path = marker_path(root, marker.stage)
    tmp = path.with_suffix(".json.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(asdict(marker), indent=2, sort_keys=True) + "\n")
        tmp.replace(path)
    except OSError as err:  # a full disk: the stage stays unfinished and runs again
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise FrtcUserError(
            f"cannot write the marker {path} of stage '{marker.stage}' ({err.strerror}): free "
            "space, then run the same command again (that stage runs again)"
        ) from None


def start_marker(root: Path, stage: Stage, upstream_runs: dict[str, str]) -> Marker:
    """Write and return a ``running`` marker with a new run id for ``stage``."""
    marker = Marker(
        stage=stage.name, fingerprint=fingerprint(stage.name, stage.config),
        run_id=uuid.uuid4().hex, upstream_runs=dict(upstream_runs), status="running",
        config=stage.config, started=time.time(),
    )  # fmt: skip
    write_marker(root, marker)
    return marker


def finish_marker(root: Path, marker: Marker, outputs: Sequence[Path] = ()) -> Marker:
    """Mark ``marker``'s execution ``done`` with its wall time and the digests of ``outputs``
    (a later edit or corruption of a file, or a file deleted from or added to a folder, makes
    the stage run again)."""
    marker.status = "done"
    marker.seconds = time.time() - marker.started
    kept = [path for path in outputs if path.exists()]
    marker.outputs = {_output_key(root, path): output_digest(path) for path in kept}
    write_marker(root, marker)
    return marker


def file_digest(path: Path) -> str:
    """``sha256:<hex>`` of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return "sha256:" + digest.hexdigest()


def output_digest(path: Path) -> str:
    """:func:`file_digest` of a file; of a folder, :func:`listing_digest` (its files' bytes are
    not read: a dataset's videos or a latent cache are large)."""
    return listing_digest(path) if path.is_dir() else file_digest(path)


def listing_digest(folder: Path) -> str:
    """``listing:<hex>``: the sha256 of every file's path under ``folder`` and its size, so a
    deleted, added or truncated file changes it."""
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        digest.update(f"{path.relative_to(folder).as_posix()}\0{path.stat().st_size}\n".encode())
    return "listing:" + digest.hexdigest()


def _output_key(root: Path, path: Path) -> str:
    """``path`` relative to ``root`` (moving the demo folder keeps reuse)."""
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return str(path)


@dataclass(frozen=True)
class Decision:
    """What the pipeline does with one stage, and why."""

    stage: str
    action: Action  # reuse the output, resume an interrupted run, or run from scratch
    reason: str  # one short phrase for the progress display
    marker: Marker | None  # the stage's current marker, if any


def plan(stages: Sequence[Stage], root: Path, rerun: Sequence[str] = ()) -> list[Decision]:
    """Decide for every stage (in order) whether to reuse, resume or run it.

    ``rerun`` names stages to run again even when finished (their downstream follows).
    """
    current: dict[str, str | None] = {}  # stage -> run id downstream will see (None: reruns)
    decisions = []
    for stage in stages:
        marker = read_marker(root, stage.name)
        action, reason = _decide(stage, root, marker, current, rerun)
        decisions.append(Decision(stage.name, action, reason, marker))
        current[stage.name] = marker.run_id if action == "reuse" and marker else None
    return decisions


def _decide(
    stage: Stage,
    root: Path,
    marker: Marker | None,
    current: dict[str, str | None],
    rerun: Sequence[str],
) -> tuple[Action, str]:
    """``(action, reason)`` for one stage given the upstream run ids as they will be."""
    if stage.name in rerun:
        return "run", "re-run requested"
    if marker is None:
        return "run", "not run yet"
    if marker.fingerprint != fingerprint(stage.name, stage.config):
        return "run", "its settings changed"
    for name in stage.upstream:
        if current.get(name) is None or marker.upstream_runs.get(name) != current[name]:
            return "run", f"upstream stage '{name}' changed"
    if marker.status != "done":
        if stage.resumable:
            return "resume", "continuing an interrupted run"
        return "run", "the last run was interrupted"
    missing = [p for p in stage.outputs if not p.exists()]
    if missing:
        return "run", f"its output {missing[0]} is missing"
    for path in stage.outputs:  # markers from before the digests were kept have none
        recorded = marker.outputs.get(_output_key(root, path))
        if recorded is not None and recorded != output_digest(path):
            return "run", f"its output {path} changed since it ran"
    return "reuse", "finished earlier with the same inputs"
