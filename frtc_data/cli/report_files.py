"""``--report FILE`` of the CLI verbs: checked before the work, written after it, one line on
failure (a folder given, a file on the way, a read-only or full disk)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError


def check_report_path(path: Path, flag: str = "--report") -> None:
    """Refuse ``path`` before any work when it is a folder or its folder cannot be made."""
    if path.is_dir():
        raise FrtcUserError(f"{flag} {path} is a folder: give a .json file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        why = err.strerror
        if isinstance(err, (FileExistsError, NotADirectoryError)):
            why = f"{err.filename} is a file, not a folder"
        raise FrtcUserError(f"cannot write {flag} {path}: {why}: choose another path") from err


def write_report_json(
    path: Path, payload: Any, *, done: str, indent: int = 2, flag: str = "--report"
) -> None:
    """Write ``payload`` as JSON; a failure is one line saying what is already ``done``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=indent) + "\n")
    except OSError as err:
        raise FrtcUserError(
            f"cannot write {flag} {path}: {err.strerror}: {done}; choose another path to keep "
            "the report"
        ) from err
