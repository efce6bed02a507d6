"""``--report FILE`` of the CLI verbs: checked before the work, written whole after it, one
line on failure (a folder given, a file on the way, a read-only or full disk)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError


def check_report_path(path: Path, example: str = "report.json", flag: str = "--report") -> None:
    """Refuse ``path`` before any work when it is a folder, a file stands where one of its
    folders would go, or its nearest existing folder cannot be written (nothing is created)."""
    if path.is_dir():
        raise FrtcUserError(f"{flag} {path} is a folder: pass a file name, e.g. {path}/{example}")
    existing = next((p for p in path.parents if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise FrtcUserError(f"cannot write {flag} {path}: {existing} is a file, not a folder")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise FrtcUserError(f"cannot write {flag} {path}: {existing} is not writable")


def write_report_json(
    path: Path, payload: Any, *, done: str, indent: int = 2, flag: str = "--report"
) -> None:
    """Write ``payload`` as JSON whole (a temporary file renamed: never half a file); a
    failure is one line saying what is already ``done``."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(payload, indent=indent) + "\n")
        tmp.replace(path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise FrtcUserError(
            f"cannot write {flag} {path} ({err.strerror}): {done}; choose another path to "
            "keep the report"
        ) from None
