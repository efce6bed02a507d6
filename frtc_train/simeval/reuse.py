"""Episodes of an earlier validation taken over where running them again would repeat them exactly.

``validate --reuse DIR`` reads ``DIR/results.json`` and ``DIR/episodes.jsonl`` (every episode's
full row, written by every validation). A group of episodes (:meth:`ValidationSettings.
task_groups`) is taken over when the earlier run

- had the same reuse key: the settings that shape an episode (scene, seed, K, time-out, camera
  size, JPEG quality, Euler steps, batch, instruction, ...), the same policy folder (every
  file's name, size and modification time) and the same frtc code for the loop, the runtime,
  the policies, the encoders and the simulators (a hash of their source), and the same
  versions of the libraries they compute with (:data:`LIBRARIES`) on the same kind of GPU
  (or none);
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
from importlib import metadata
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_train.simeval.modes import MODES, ExecMode, misalignment_modes
from frtc_train.simeval.videos import Task

EPISODES_FILE = "episodes.jsonl"
KEY_FIELDS = (
    "policy_backend", "scene", "env", "seed", "execute", "steps", "max_seconds", "image_size",
    "jpeg_quality", "te_decay", "rtc_beta", "noise_scale", "window", "task", "batch",
    "measure_errors", "policy_options",
)  # fmt: skip
CODE_PACKAGES = (
    "frtc_train/simeval", "frtc_train/runtime", "frtc_train/policies", "frtc_data/sim",
    "frtc_data/envs", "frtc_data/encoders",
)  # fmt: skip
# the distributions an episode computes through: another version may round or step differently
LIBRARIES = (
    "mujoco", "numpy", "torch", "opencv-python", "opencv-python-headless", "metaworld",
    "gymnasium", "lerobot",
)  # fmt: skip
Signature = tuple[str, str, str, bool, bool, bool]


def reuse_key(settings: Any) -> dict[str, Any]:
    """What must be equal for an earlier run's episodes to repeat (``ValidationSettings``)."""
    key = {name: getattr(settings, name) for name in KEY_FIELDS}
    key["policy_files"] = folder_signature(Path(settings.policy_dir))
    key["code"] = code_signature()
    key["libraries"] = library_versions()
    key["accelerator"] = accelerator()
    return key


def accelerator() -> str:
    """The GPU a policy may compute on here (a VLA picks it up by default), else ``cpu``."""
    import torch

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"


def library_versions() -> dict[str, str | None]:
    """The installed version of each of :data:`LIBRARIES` (None: not installed)."""
    versions: dict[str, str | None] = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def folder_signature(folder: Path) -> str:
    """sha256 of every file's relative name, size and modification time under ``folder`` (a
    file stands for the folder holding it: ``--policy CKPT/config.json`` loads ``CKPT``)."""
    folder = folder.parent if folder.is_file() else folder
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
    """The episodes of the validation in ``folder``, ready to be taken over group by group.

    A results.json or episodes.jsonl that cannot be read is refused (:class:`FrtcUserError`);
    one of another run or another frtc version takes nothing over (``refused`` says why).
    """

    def __init__(self, folder: Path, key: dict[str, Any]) -> None:
        self.folder = folder
        self.rows: dict[tuple[Signature, int, int], dict[str, Any]] = {}
        self.indices: dict[tuple[Signature, int], set[int]] = defaultdict(set)
        self._full: list[dict[str, Any]] = []  # every earlier episode's full row
        self.refused = self._refusal(folder, key)
        if self.refused is None:
            self._index()

    def _refusal(self, folder: Path, key: dict[str, Any]) -> str | None:
        results, episodes = folder / "results.json", folder / EPISODES_FILE
        if not results.is_file() or not episodes.is_file():
            return f"{folder} has no {results.name} and {episodes.name} of a validation"
        earlier = _read_json(results)
        if not isinstance(earlier, dict) or not isinstance(earlier.get("reuse_key"), dict):
            return f"its {results.name} has no reuse key (not a validation of this frtc version)"
        changed = [n for n, v in key.items() if earlier["reuse_key"].get(n) != _jsonable(v)]
        if changed:
            verb = "differs" if len(changed) == 1 else "differ"
            return f"its {', '.join(changed)} {verb} from this run's"
        self._full = _read_rows(episodes)
        listed = {_outcome(r) for r in earlier.get("episodes") or [] if isinstance(r, dict)}
        if {_outcome(r) for r in self._full} != listed:
            return f"its {episodes.name} is not the episodes its {results.name} lists"
        return None

    def _index(self) -> None:
        known = {**MODES, **misalignment_modes()}  # compared adapters' modes are never reused
        for row in self._full:
            mode = known.get(row["mode"])
            signature = None if mode is None else mode_signature(mode)
            if signature is not None:
                delay, index = int(row["delay"]), int(row["index"])
                self.rows[(signature, delay, index)] = row
                self.indices[(signature, delay)].add(index)  # two modes may share a signature

    def take(self, group: list[Task], mode: ExecMode, batch: int) -> list[dict[str, Any]] | None:
        """The rows of ``group`` (one mode and delay, consecutive indices) as the earlier run
        gave them, renamed to ``mode``; None unless it ran exactly that group."""
        signature = mode_signature(mode)
        if self.refused is not None or signature is None:
            return None
        delay, start, stop = group[0][1], group[0][2], group[-1][2] + 1
        ran = len(self.indices.get((signature, delay), ()))
        if start % batch or min(start + batch, ran) != stop:
            return None
        rows = [self.rows.get((signature, delay, index)) for _, _, index in group]
        if any(row is None for row in rows):
            return None
        return [{**row, "mode": mode.name} for row in rows if row is not None]


def load_earlier(folder: Path, settings: Any) -> EarlierRun:
    """The earlier run in ``folder`` (``refused`` says why none of it can be taken over)."""
    if not folder.is_dir():
        what = "is a file, not a folder" if folder.exists() else "no such folder"
        raise FrtcUserError(f"--reuse {folder}: {what} (pass a validate output folder)")
    return EarlierRun(folder, reuse_key(settings))


FULL_ROW_KEYS = ("mode", "delay", "index", "success", "success_step", "steps", "stall_steps",
                 "kinematics", "profile")  # fmt: skip


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FrtcUserError(
            f"--reuse {path.parent}: {path.name} is not readable JSON ({err}); pass the output "
            "folder of an earlier frtc-train validate, or drop --reuse"
        ) from err


def _read_rows(path: Path) -> list[dict[str, Any]]:
    """The full episode rows of ``episodes.jsonl`` (one bad line is refused, naming it)."""
    rows = []
    with path.open() as handle:
        for number, line in enumerate(handle, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as err:
                row, problem = None, f"is not JSON ({err.msg})"
            else:
                missing = [k for k in FULL_ROW_KEYS if not isinstance(row, dict) or k not in row]
                problem = f"lacks '{missing[0]}'" if missing else ""
            if problem:
                raise FrtcUserError(
                    f"--reuse {path.parent}: line {number} of {path.name} {problem}; pass the "
                    "output folder of an earlier frtc-train validate, or drop --reuse"
                )
            rows.append(row)
    return rows


def _outcome(row: dict[str, Any]) -> tuple[Any, ...]:
    """What results.json's light row and episodes.jsonl's full row of an episode share."""
    return tuple(row.get(k) for k in ("mode", "delay", "index", "success", "success_step", "steps"))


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
