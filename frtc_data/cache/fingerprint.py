"""The dataset fingerprint recorded in cache manifests.

``sha256`` (hex, prefixed ``v1:``) over, in sorted relative-path order:

- ``meta/info.json`` parsed and re-serialised with sorted keys (formatting does not count);
- every ``meta/episodes/**/*.parquet`` and ``data/**/*.parquet``: path, size and full content
  (these files are small: numbers only);
- every ``videos/**/*.mp4``: path, size and the first and last 1 MiB (re-encoding or editing
  a video changes its size or its container index, which sits at one end of the file).

It is stable (same files -> same value, wherever the folder lives; no timestamps), cheap
(videos are never read in full) and changes whenever the data, the episode layout or the
features change. ``meta/stats.json``, ``meta/tasks.parquet`` and the README are not part of
it: they do not change what the cache holds.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

VERSION = "v1"
_VIDEO_WINDOW = 1 << 20


def dataset_fingerprint(root: str | Path) -> str:
    """Fingerprint of the LeRobot dataset at ``root`` (see the module docstring)."""
    root = Path(root)
    digest = hashlib.sha256(b"frtc-dataset-fingerprint-" + VERSION.encode())
    info = json.loads((root / "meta" / "info.json").read_text())
    digest.update(json.dumps(info, sort_keys=True).encode())
    full = sorted([*root.glob("meta/episodes/**/*.parquet"), *root.glob("data/**/*.parquet")])
    for path in full:
        _update_header(digest, root, path)
        with path.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 22), b""):
                digest.update(block)
    for path in sorted(root.glob("videos/**/*.mp4")):
        size = _update_header(digest, root, path)
        with path.open("rb") as handle:
            digest.update(handle.read(_VIDEO_WINDOW))
            if size > _VIDEO_WINDOW:
                handle.seek(max(size - _VIDEO_WINDOW, _VIDEO_WINDOW))
                digest.update(handle.read())
    return f"{VERSION}:{digest.hexdigest()}"


def _update_header(digest: hashlib._Hash, root: Path, path: Path) -> int:
    """Hash a file's relative path and size; return the size."""
    size = path.stat().st_size
    digest.update(f"\n{path.relative_to(root).as_posix()}|{size}\n".encode())
    return size
