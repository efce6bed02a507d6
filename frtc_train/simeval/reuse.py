"""Episodes of an earlier validation taken over where running them again would repeat them exactly.

``validate --reuse DIR`` reads ``DIR/results.json`` and ``DIR/episodes.jsonl`` (every episode's
full row, written by every validation). A group of episodes (:meth:`ValidationSettings.
task_groups`) is taken over when the earlier run

- had the same reuse key: the settings that shape an episode (scene, seed, K, time-out, camera
  size, JPEG quality, Euler steps, batch, instruction, ...), the same policy folder (every
  file's name, size and modification time) and the same frtc code for the loop, the runtime,
  the policies, the encoders and the simulators (a hash of their source);
- ran a mode that executes the same way (:func:`mode_signature`: what the policy conditions on,
  which rows run, stall, ensembling, whether errors are scored). Modes served by an adapter are
  never taken over: the adapter may have been retrained;
- ran that group exactly: the same delay and the same consecutive indices side by side (a
  batched row depends on its batch).

Those rows are what the episodes would give again, bit for bit (tested), so a validation that
reuses the misalignment analysis's ``sync``, stale-pair and true-pair rows gives the same
results as one that runs them.
"""

from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_train.simeval.modes import MODES, ExecMode, misalignment_modes
from frtc_train.simeval.videos import Task

EPISODES_FILE = "episodes.jsonl"
KEY_FIELDS = (
    "policy_backend", "scene", "env", "seed", "execute", "steps", "max_seconds", "image_size",
    "jpeg_quality", "te_decay", "rtc_beta", "noise_scale", "window", "task", "batch",
    "measure_errors",
)  # fmt: skip
CODE_PACKAGES = (
    "frtc_train/simeval", "frtc_train/runtime", "frtc_train/policies", "frtc_data/sim",
    "frtc_data/envs", "frtc_data/encoders",
)  # fmt: skip
Signature = tuple[str, str, str, bool, bool, bool]


def reuse_key(settings: Any) -> dict[str, Any]:
    """What must be equal for an earlier run's episodes to repeat (``ValidationSettings``)."""
    key = {name: getattr(settings, name) for name in KEY_FIELDS}
    key["policy_files"] = folder_signature(Path(settings.policy_dir))
    key["code"] = code_signature()
    return key


def folder_signature(folder: Path) -> str:
    """sha256 of every file's relative name, size and modification time under ``folder``."""
    digest = hashlib.sha256()
    files = sorted(p for p in folder.rglob("*") if p.is_file()) if folder.is_dir() else []
    for path in files:
        stat = path.stat()
        digest.update(f"{path.relative_to(folder)}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def code_signature() -> str:
    """sha256 of the source of the packages an episode runs through (:data:`CODE_PACKAGES`)."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in CODE_PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def mode_signature(mode: ExecMode) -> Signature | None:
    """How ``mode`` executes; None for modes an adapter serves (never taken over)."""
    if mode.needs_adapter_folder:
        return None
    return (mode.runtime, mode.observation, mode.state, mode.stall, mode.ensemble, mode.predicts)


class EarlierRun:
    """The episodes of the validation in ``folder``, ready to be taken over group by group."""

    def __init__(self, folder: Path, key: dict[str, Any]) -> None:
        self.folder = folder
        self.refused = self._refusal(folder, key)
        self.rows: dict[tuple[Signature, int, int], dict[str, Any]] = {}
        self.counts: dict[tuple[Signature, int], int] = defaultdict(int)
        if self.refused is None:
            self._index()

    def _refusal(self, folder: Path, key: dict[str, Any]) -> str | None:
        results, episodes = folder / "results.json", folder / EPISODES_FILE
        if not results.is_file() or not episodes.is_file():
            return f"{folder} has no {results.name} and {episodes.name} of a validation"
        earlier = json.loads(results.read_text()).get("reuse_key") or {}
        changed = [name for name, value in key.items() if earlier.get(name) != _jsonable(value)]
        if changed:
            verb = "differs" if len(changed) == 1 else "differ"
            return f"its {', '.join(changed)} {verb} from this run's"
        return None

    def _index(self) -> None:
        known = {**MODES, **misalignment_modes()}  # compared adapters' modes are never reused
        with (self.folder / EPISODES_FILE).open() as handle:
            rows = [json.loads(line) for line in handle if line.strip()]
        for row in rows:
            mode = known.get(row["mode"])
            signature = None if mode is None else mode_signature(mode)
            if signature is not None:
                self.rows[(signature, int(row["delay"]), int(row["index"]))] = row
                self.counts[(signature, int(row["delay"]))] += 1

    def take(self, group: list[Task], mode: ExecMode, batch: int) -> list[dict[str, Any]] | None:
        """The rows of ``group`` (one mode and delay, consecutive indices) as the earlier run
        gave them, renamed to ``mode``; None unless it ran exactly that group."""
        signature = mode_signature(mode)
        if self.refused is not None or signature is None:
            return None
        delay, start, stop = group[0][1], group[0][2], group[-1][2] + 1
        ran = self.counts.get((signature, delay), 0)
        if start % batch or min(start + batch, ran) != stop:
            return None
        rows = [self.rows.get((signature, delay, index)) for _, _, index in group]
        if any(row is None for row in rows):
            return None
        return [{**row, "mode": mode.name} for row in rows if row is not None]


def load_earlier(folder: Path, settings: Any) -> EarlierRun:
    """The earlier run in ``folder`` (``refused`` says why none of it can be taken over)."""
    if not folder.is_dir():
        raise FrtcUserError(f"--reuse {folder}: no such folder (a validate output folder)")
    return EarlierRun(folder, reuse_key(settings))


def write_episodes(rows: list[dict[str, Any]], folder: Path) -> Path:
    """Every episode's full row, one JSON object per line (what a later ``--reuse`` reads)."""
    path = folder / EPISODES_FILE
    with path.open("w") as handle:
        for row in rows:
            handle.write(json.dumps(row, default=_tolist) + "\n")
    return path


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=_tolist))


def _tolist(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
