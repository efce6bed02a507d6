"""Validation outputs: results.json, results.csv, results.md and PNG plots.

``results.json`` holds the settings, one row per (mode, delay) (success rate with its 95 %
Wilson interval, steps and time to success, boundary/inside kinematics, oracle errors, the
boundary profile) and one light row per episode; ``episodes.jsonl`` every episode's full row
(what ``validate --reuse`` reads). ``results.csv`` is the rows without the
profile. Plots: ``success_vs_delay.png`` (success per mode over delay, with the intervals) and
``kinematics.png`` (mean |velocity| and |acceleration| around chunk boundaries at each delay).
``results.md`` also compares every mode with ``futurertc`` (else ``oracle``, else ``sync``) at
the largest delay episode by episode (:mod:`frtc_train.simeval.paired`), and after a gap
analysis (``--analysis gap``) prints its table, also in ``results.json`` under ``gap``
(:mod:`frtc_train.simeval.gap`).
With recorded clips, ``videos/state_<i>_d<d>.mp4`` (:mod:`frtc_train.simeval.videos`), listed
in ``results.json`` under ``videos`` relative to the folder.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path
from typing import Any

from frtc_data.errors import FrtcUserError
from frtc_train.simeval.gap import gap_markdown, gap_summary
from frtc_train.simeval.metrics import CHUNK_ERRORS, ORDERS
from frtc_train.simeval.paired import compare, format_p, outcomes
from frtc_train.simeval.reuse import EPISODES_FILE, write_episodes
from frtc_train.simeval.videos import VIDEO_DIR, Clips, write_videos

VIDEO_STAGING = f".{VIDEO_DIR}.partial"  # where the videos are encoded before they move in
FULL_EPISODES = "full_episodes"  # results key of every episode's full row (episodes.jsonl)
CSV_FIELDS = [
    "mode", "delay", "episodes", "successes", "success_rate", "ci95_low", "ci95_high",
    "mean_steps", "mean_stall_steps", "steps_to_success", "time_to_success_s",
    *(f"{n}_{w}" for n in ORDERS for w in ("boundary", "inside")),
    *CHUNK_ERRORS,
]  # fmt: skip
MISALIGNMENT_PREFIXES = ("stale_obs/", "true_obs/")
OUTPUT_FILES = {  # write_outputs' paths by name (and episodes.jsonl)
    "json": "results.json", "csv": "results.csv", "markdown": "results.md",
    "success_plot": "success_vs_delay.png", "kinematics_plot": "kinematics.png",
}  # fmt: skip


def write_outputs(
    results: dict[str, Any], folder: Path, clips: Clips | None = None
) -> dict[str, Path]:
    """Write every output into ``folder`` (and the videos of ``clips``); return name -> path.

    Sets ``results["videos"]``: the video files relative to ``folder``. The videos (the slow
    part) are encoded beside the folder's earlier outputs and moved in last, so an error or
    Ctrl-C while they encode leaves an earlier validation's files as they were.
    """
    check_output(folder)
    folder.mkdir(parents=True, exist_ok=True)
    staging = folder / VIDEO_STAGING
    shutil.rmtree(staging, ignore_errors=True)  # left by a run that was killed
    try:
        encoded = write_videos(clips, results, staging) if clips else []
        videos = [folder / VIDEO_DIR / p.name for p in encoded]
        results["videos"] = [str(p.relative_to(folder)) for p in videos]
        paths = _write_tables(results, folder)
        for source, target in zip(encoded, videos, strict=True):
            target.parent.mkdir(exist_ok=True)
            source.replace(target)
        _remove_earlier_videos(folder / VIDEO_DIR, videos)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return paths


def _write_tables(results: dict[str, Any], folder: Path) -> dict[str, Path]:
    """results.json, episodes.jsonl, results.csv, results.md and the plots in ``folder``."""
    paths = {name: folder / file for name, file in OUTPUT_FILES.items()}
    gap = gap_summary(results)
    if gap:
        results["gap"] = gap
    full = results.pop(FULL_EPISODES, None)
    if full is not None:  # every episode's full row, for a later validate --reuse
        paths["episodes"] = write_episodes(full, folder)
    paths["json"].write_text(json.dumps(results, indent=1, default=_json_default) + "\n")
    with paths["csv"].open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in results["rows"]:
            writer.writerow({k: "" if row.get(k) is None else row[k] for k in CSV_FIELDS})
    paths["markdown"].write_text(markdown(results))
    plot_success(results, paths["success_plot"])
    plot_kinematics(results, paths["kinematics_plot"])
    return paths


def check_output(folder: Path) -> None:
    """Refuse an output folder the outputs cannot be written into (a file, or a folder holding
    a folder where an output file goes), before any episode runs."""
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        where = "" if existing == folder else f" ({existing} is a file)"
        raise FrtcUserError(
            f"--output {folder}{where} is no folder: pass a folder (it is created if missing)"
        )
    if existing != folder:
        return
    names = [*OUTPUT_FILES.values(), EPISODES_FILE]
    blocked = [n for n in names if (folder / n).is_dir()]
    blocked += (
        [VIDEO_DIR] if (folder / VIDEO_DIR).exists() and not (folder / VIDEO_DIR).is_dir() else []
    )
    if blocked:
        raise FrtcUserError(
            f"--output {folder}: {folder / blocked[0]} is in the way of an output of that name; "
            "move it or pass another --output"
        )


def _remove_earlier_videos(folder: Path, written: list[Path]) -> None:
    """Delete the videos an earlier validation left in ``folder`` (``state_<i>_d<d>.mp4``)
    that this one did not write: results.json lists only its own."""
    if folder.is_dir():
        for path in folder.glob("state_*_d*.mp4"):
            if path not in written:
                path.unlink()


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def _pct(x: float | None) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.0f}"


def _num(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}g}"


def _split(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    mis = [r for r in rows if r["mode"].startswith(MISALIGNMENT_PREFIXES)]
    return [r for r in rows if r not in mis], mis


def _episodes_line(settings: dict[str, Any]) -> str:
    """``50 episodes per cell`` or, with a count per delay, ``episodes per cell: d=2 50, ...``."""
    counts = settings.get("episodes_per_delay")
    free = settings.get("delay_free") or 0
    reference = f" (sync at d=0, the delay-free reference: {free})" if free else ""
    if not counts:
        return f"{settings['episodes']} episodes per cell{reference}"
    pairs = ", ".join(f"d={d} {n}" for d, n in zip(settings["delays"], counts, strict=True))
    return f"episodes per cell: {pairs}{reference}"


def markdown(results: dict[str, Any]) -> str:
    """Success per mode and delay, details at the largest delay, the misalignment table."""
    main, mis = _split(results["rows"])
    s = results["settings"]
    lines = [
        f"# Asynchronous execution in {s.get('env') or 'the MuJoCo scene'}",
        "",
        f"{_episodes_line(s)}, K = {s['execute']}, seed {s['seed']}, policy "
        f"{s['policy_backend']} ({s['policy_dir']}), adapter {s['adapter_dir']}.",
        "",
    ]
    if main:
        lines += _success_table(main, "Success rate % [95 % Wilson interval] by delay d")
        lines += ["", *_detail_table(main)]
        lines += _paired_table(main, results.get("episodes", []))
        lines += gap_markdown(results)
    if mis:
        lines += ["", *_success_table(mis, "Misalignment analysis: success % by delay d")]
    return "\n".join(lines) + "\n"


def _success_table(rows: list[dict[str, Any]], title: str) -> list[str]:
    delays = sorted({r["delay"] for r in rows})
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    cell = {(r["mode"], r["delay"]): r for r in rows}
    out = [f"## {title}", "", "| mode | " + " | ".join(f"d={d}" for d in delays) + " |"]
    out.append("|---|" + "---|" * len(delays))
    for m in modes:
        cells = []
        for d in delays:
            r = cell.get((m, d))
            cells.append(
                "" if r is None
                else f"{_pct(r['success_rate'])} [{_pct(r['ci95_low'])}–{_pct(r['ci95_high'])}]"
            )  # fmt: skip
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    return out


PAIRED_REFERENCES = ("futurertc", "oracle", "sync")  # the first that ran is the reference


def _paired_table(rows: list[dict[str, Any]], episodes: list[dict[str, Any]]) -> list[str]:
    """Every mode against the reference mode at the largest delay, episode by episode."""
    d = max(r["delay"] for r in rows)
    modes = [r["mode"] for r in rows if r["delay"] == d]
    reference = next((m for m in PAIRED_REFERENCES if m in modes), None)
    table = outcomes(episodes)
    pairs = [compare(table, m, reference, d) for m in modes if reference and m != reference]
    known = [c for c in pairs if c is not None and c.episodes]
    if not known:
        return []
    out = [
        "",
        f"## Paired against `{reference}` at d = {d} (the same initial states; exact McNemar)",
        "",
        f"| mode | minus {reference} (points) | shared states | solved by the mode only "
        f"| by {reference} only | p |",
        "|---|---|---|---|---|---|",
    ]
    for c in known:
        out.append(
            f"| {c.a} | {c.difference:+.0f} | {c.episodes} | {c.a_only} | {c.b_only} "
            f"| {format_p(c.p_value)} |"
        )
    return out


def _detail_table(rows: list[dict[str, Any]]) -> list[str]:
    d = max(r["delay"] for r in rows)
    out = [
        f"## Details at d = {d} (kinematics: mean norm in raw action units / s^n, "
        "boundary / inside)",
        "",
        "| mode | success % | steps to success | time to success (s) | velocity | acceleration "
        "| jerk | latent MSE vs oracle (stale frame's) | state error vs oracle (stale state's) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in (r for r in rows if r["delay"] == d):
        kin = [f"{_num(r[f'{n}_boundary'])} / {_num(r[f'{n}_inside'])}" for n in ORDERS]
        out.append(
            f"| {r['mode']} | {_pct(r['success_rate'])} | {_num(r['steps_to_success'])} | "
            f"{_num(r['time_to_success_s'])} | " + " | ".join(kin) + f" | "
            f"{_against(r, 'latent_error')} | {_against(r, 'state_error')} |"
        )
    return out


def _against(row: dict[str, Any], name: str) -> str:
    """``"<error> (<the stale input's error>)"``; the bracket is left out where not measured."""
    stale = row.get(f"stale_{name}")
    return _num(row.get(name)) + ("" if stale is None else f" ({_num(stale)})")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_success(results: dict[str, Any], path: Path) -> None:
    """Success rate vs delay, one line per mode, Wilson intervals as error bars."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    main, mis = _split(results["rows"])
    main = main or mis  # a misalignment-only run plots its eight pairs
    for mode in dict.fromkeys(r["mode"] for r in main):
        rows = sorted((r for r in main if r["mode"] == mode), key=lambda r: r["delay"])
        x = [r["delay"] for r in rows]
        y = [100 * r["success_rate"] for r in rows]
        err = [  # clipped: at 0 % or 100 % the Wilson bound equals the rate up to rounding
            [max(0.0, 100 * (r["success_rate"] - r["ci95_low"])) for r in rows],
            [max(0.0, 100 * (r["ci95_high"] - r["success_rate"])) for r in rows],
        ]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=mode)
    ax.set_xlabel("inference delay d (control steps)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_kinematics(results: dict[str, Any], path: Path) -> None:
    """Mean |velocity| and |acceleration| around chunk boundaries per mode, one column per delay."""
    plt = _pyplot()
    main, mis = _split(results["rows"])
    main = main or mis
    delays = sorted({r["delay"] for r in main}) or [0]
    fig, axes = plt.subplots(2, len(delays), figsize=(4 * len(delays), 6), squeeze=False)
    window = int(results["settings"]["window"])
    offsets = list(range(-window, window + 1))
    for col, d in enumerate(delays):
        for row, name in enumerate(("velocity", "acceleration")):
            ax = axes[row][col]
            for r in (r for r in main if r["delay"] == d):
                values = [math.nan if v is None else v for v in r["profile"][name]]
                ax.plot(offsets, values, marker=".", label=r["mode"])
            ax.axvline(0, color="grey", lw=0.8, ls="--")
            ax.set_title(f"{name}, d = {d}", fontsize=9)
            ax.set_xlabel("steps from chunk boundary")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
