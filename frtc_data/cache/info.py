"""Summary of a cache folder (``frtc-data cache-info``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from frtc_data.cache.format import (
    LOCK_FILE,
    completed_episodes,
    layout_problems,
    read_manifest,
)


def _disk_usage(root: Path) -> tuple[int, int]:
    """(allocated bytes, apparent bytes) of every file under ``root``."""
    allocated = apparent = 0
    for dirpath, _, files in os.walk(root):
        for name in files:
            if name == LOCK_FILE and dirpath == str(root):
                continue  # a running cache-latents' lock, not cache data
            try:
                stat = (Path(dirpath) / name).stat()
            except FileNotFoundError:  # renamed or removed by a cache-latents run meanwhile
                continue
            allocated += stat.st_blocks * 512
            apparent += stat.st_size
    return allocated, apparent


def cache_summary(root: str | Path) -> dict[str, Any]:
    """Episodes, frames, completeness, size on disk, per-camera grid and dtype."""
    root = Path(root)
    manifest = read_manifest(root)
    done = completed_episodes(root)
    complete_frames = sum(e.length for e in manifest.episodes if e.index in done)
    allocated, apparent = _disk_usage(root)
    return {
        "path": str(root),
        "encoder": manifest.encoder.name,
        "encoder_config": manifest.encoder.config,
        "weights_sha256": manifest.encoder.weights_sha256,
        "dataset_fingerprint": manifest.dataset_fingerprint,
        "fps": manifest.fps,
        "episodes": len(manifest.episodes),
        "episodes_complete": len(done),
        "frames": manifest.num_frames,
        "frames_complete": complete_frames,
        "complete": len(done) == len(manifest.episodes),
        "problems": layout_problems(root, manifest),  # missing or wrong-size arrays
        "finalized": manifest.is_complete,
        "state_dim": manifest.state_dim,
        "action_dim": manifest.action_dim,
        "state_key": manifest.state_key,
        "action_key": manifest.action_key,
        "robot_type": manifest.robot_type,
        "tasks": list(manifest.tasks),
        "bytes_on_disk": allocated,
        "bytes_apparent": apparent,
        "cameras": [
            {"key": c.key, "grid": c.grid, "tokens": c.tokens, "dim": c.dim, "dtype": c.dtype}
            for c in manifest.cameras
        ],
    }


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def _tasks(tasks: list[str]) -> str:
    """``2: 'pick', 'place'`` (the first three), or what an old cache without tasks means."""
    if not tasks:
        return "none recorded (an older cache: every frame reads as task '')"
    shown = ", ".join(repr(t) for t in tasks[:3])
    return f"{len(tasks)}: {shown}" + (", ..." if len(tasks) > 3 else "")


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable lines of :func:`cache_summary`."""
    if summary.get("problems"):
        state = (
            f"DAMAGED ({'; '.join(summary['problems'][:3])}): delete the folder and build it "
            "again with cache-latents"
        )
    elif summary["complete"] and summary["finalized"]:
        state = "complete"
    elif summary["complete"]:
        state = "all episodes written, not finalised (rerun cache-latents to finish)"
    else:
        state = "INCOMPLETE (rerun the same cache-latents command to resume)"
    lines = [
        f"cache      {summary['path']}",
        f"encoder    {summary['encoder']} {summary['encoder_config']}"
        + (f" weights {summary['weights_sha256'][:12]}" if summary["weights_sha256"] else ""),
        f"dataset    {summary['dataset_fingerprint'][:19]}  fps {summary['fps']:g}",
        f"episodes   {summary['episodes_complete']}/{summary['episodes']} complete",
        f"frames     {summary['frames_complete']}/{summary['frames']}",
        f"status     {state}",
        f"state/act  {summary['state_dim']} / {summary['action_dim']} dims "
        f"({summary['state_key']} / {summary['action_key']})"
        + (f"  robot_type {summary['robot_type']}" if summary["robot_type"] else ""),
        f"tasks      {_tasks(summary['tasks'])}",
        f"on disk    {_size(summary['bytes_on_disk'])} "
        f"(apparent {_size(summary['bytes_apparent'])})",
    ]
    for cam in summary["cameras"]:
        gh, gw = cam["grid"]
        lines.append(
            f"camera     {cam['key']}: grid {gh}x{gw} ({cam['tokens']} tokens) x {cam['dim']}, "
            f"{cam['dtype']}"
        )
    return "\n".join(lines)
