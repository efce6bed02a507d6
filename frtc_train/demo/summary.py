"""The demo's closing print: stage times, the validation table, where the plots are.

Also writes ``ROOT/demo.json`` (the same facts, machine-readable) for the notebooks.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_train.demo.heldout import heldout_check, read_eval_log
from frtc_train.demo.runner import StageResult
from frtc_train.demo.stages import DemoPaths
from frtc_train.demo.targets import check_targets, format_checks, misalignment_checks
from frtc_train.simeval.gap import gap_markdown
from frtc_train.trainer.logs import EVAL_LOG

SUMMARY_FILE = "demo.json"
PLOTS = ("success_vs_delay.png", "kinematics.png")
# the package's notebooks (in a source checkout a link to notebooks/): the printed path is
# one that exists wherever the demo is started from
NOTEBOOK_DIR = (Path(__file__).resolve().parents[1] / "notebooks").resolve()
NOTEBOOKS = (
    "01_dataset.ipynb",
    "02_latent_cache.ipynb",
    "03_adapter_gates.ipynb",
    "04_async_kinematics.ipynb",
)


def headline(results: dict[str, Any]) -> str:
    """One line: success of the key modes at the largest delay, from ``results.json``."""
    rows = results.get("rows", [])
    if not rows:
        return "validation produced no rows"
    d = max(int(r["delay"]) for r in rows)
    by_mode = {r["mode"]: r for r in rows if int(r["delay"]) == d}
    parts = [
        f"{mode} {100 * by_mode[mode]['success_rate']:.0f} %"
        for mode in ("sync", "naive_async", "stale", "futurertc", "oracle")
        if mode in by_mode
    ]
    n = by_mode[next(iter(by_mode))].get("episodes")
    episodes = f" over {n} episodes" if n else ""
    return f"success at d = {d}{episodes}: " + ", ".join(parts)


def write_summary(root: Path, size: str, stages: Sequence[StageResult]) -> dict[str, Any]:
    """Write ``ROOT/demo.json`` and return it."""
    p = DemoPaths(root)
    summary = {
        "size": size,
        "root": str(root),
        "stages": [asdict(s) for s in stages],
        "paths": {  # those this demo wrote (a MetaWorld demo records no MCAP, runs no gap)
            name: str(path) for name, path in {
                "recordings": p.recordings, "dataset": p.dataset, "policy": p.policy / "model",
                "cache": p.cache, "adapter": p.adapter / "model",
                "ablation": p.ablation / "model", "validation": p.validation,
                "misalignment": p.misalignment, "gap": p.gap,
            }.items() if path.exists()
        },
        "plots": [str(p.validation / name) for name in PLOTS if (p.validation / name).is_file()],
        "total_seconds": sum(s.seconds for s in stages if s.status != "reused"),
    }  # fmt: skip
    path, tmp = root / SUMMARY_FILE, root / f".{SUMMARY_FILE}.tmp"
    try:  # temp file + rename: a full disk keeps the last demo.json whole
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        tmp.replace(path)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise FrtcUserError(
            f"cannot write {path} ({err.strerror}): free space (or make the folder "
            "writable), then run the same command again (every stage is reused)"
        ) from None
    return summary


def _load(path: Path) -> dict[str, Any]:
    """A ``results.json`` (empty when the file is absent)."""
    return json.loads(path.read_text()) if path.is_file() else {}


def format_summary(root: Path, summary: dict[str, Any]) -> str:
    """The text printed at the end of a successful demo."""
    p = DemoPaths(root)
    lines = ["", "== stages"]
    for s in summary["stages"]:
        lines.append(f"  {s['name']:<9} {s['status']:<8} {s['seconds']:7.0f} s  {s['title']}")
    lines.append(f"  this run: {summary['total_seconds']:.0f} s (reused stages not counted)")
    regime = p.misalignment / "results.md"
    if regime.is_file():
        lines += ["", "== misalignment analysis (frozen policy, no adapter)", ""]
        lines += [regime.read_text().rstrip()]
    table = p.validation / "results.md"
    if table.is_file():
        lines += ["", "== validation", "", table.read_text().rstrip()]
    results = p.validation / "results.json"
    videos: list[str] = []
    mis_results = _load(p.misalignment / "results.json")
    mis_rows = mis_results.get("rows", [])
    if results.is_file() or mis_rows:
        loaded = json.loads(results.read_text()) if results.is_file() else {}
        rows, videos = loaded.get("rows", []), loaded.get("videos", [])
        if rows:
            lines += ["", headline({"rows": rows})]
        episodes = loaded.get("episodes", [])
        mis_episodes = mis_results.get("episodes", [])
        checks = check_targets(rows, episodes) + misalignment_checks(mis_rows, mis_episodes)
        heldout = heldout_check(read_eval_log(p.adapter / EVAL_LOG))
        checks += [] if heldout is None else [heldout]
        if checks:
            lines += ['what the demo should show (docs/demo.md, "What the demo shows"):']
            lines += [format_checks(checks)]
    gap = gap_markdown(_load(p.gap / "results.json"))
    if gap:
        lines += ["", "== " + gap[1].lstrip("# ") + " (validate --analysis gap)", *gap[2:]]
    # only paths that are there (a reused stage's folder may have lost its videos since)
    lines += ["", "plots:"] + [f"  {path}" for path in summary["plots"] if Path(path).is_file()]
    clips = [p.validation / video for video in videos if (p.validation / video).is_file()]
    if clips:
        lines += ["videos (the modes side by side):"] + [f"  {clip}" for clip in clips]
    tables = [p.validation / "results.md", p.validation / "results.csv", p.gap / "results.md"]
    lines += [
        f"tables: {', '.join(str(t) for t in tables if t.is_file())}",
        f"notebooks: FRTC_DEMO_DIR={root} jupyter execute {NOTEBOOK_DIR}/NAME.ipynb "
        f"(headless), or jupyter lab {NOTEBOOK_DIR} after pip install jupyterlab  "
        f"({', '.join(NOTEBOOKS)})",
    ]
    return "\n".join(lines)
