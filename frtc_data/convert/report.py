"""The conversion report: per episode and per stream, and where every mapped message went.

JSON shape (``--report``)::

    {"output": str, "fps": int, "robot_type": str, "clock": "header" | "log",
     "on_stale": str, "max_gap_s": float | None,
     "episodes": [{"index", "input", "position", "task", "frames", "duration_s", "span_s",
                   "start_ns", "stale_ticks", "after_gap_s",
                   "streams": [{"feature", "topic", "msgtype", "latched", "clock", "clock_note",
                                "samples", "rate_hz", "skew_ms", "stale_ticks", "used",
                                "unstamped", "joint_sets"}],
                   "nonfinite_values": {feature: int}}],
     "dropped_episodes": [{"input", "position", "frames", "reason"}],
     "inputs": [{"path", "parts", "salvage", "gaps", "decoded_images", "max_buffered_images",
                 "topics": {topic: {"messages", "used", "unused": {...},
                                    "first_undecodable"?}}}],
     "totals": {"episodes", "frames", "stale_ticks", "messages", "used", "unused",
                "nonfinite_values": {feature: int}}}

For every input and mapped topic ``messages == used + sum(unused.values())``. ``unused``
counts ``no_capture_stamp`` (left out of a stream on the header clock: see
:data:`~frtc_data.convert.scan.MAX_UNSTAMPED_SHARE`), ``undecodable`` (image messages whose
data could not be decoded when the converter took them: dropped frames, the ticks took the
camera's previous decodable frame; the topic's entry then has ``first_undecodable``:
``{"message", "log_time_ns", "reason"}``) and, by where the message's stamp falls:
``superseded`` (inside an episode, but a newer sample was taken at every tick),
``before_first_tick``, ``after_last_tick``, ``between_episodes`` and ``dropped_episodes``.
``nonfinite_values`` counts NaN / inf values written, per numeric feature that has any.
``parts`` (only for a split ROS1 bag, see :mod:`frtc_data.readers.splits`) lists its files
in part order; ``path`` is the first. ``gaps`` lists the silences (every mapped stream
without a message for longer than ``max_gap_s``) at which an input was split; the episode
after one has ``after_gap_s``.
``joint_sets`` (None unless merged) says how a topic fed by several publishers' joint sets
was merged per joint (:mod:`~frtc_data.convert.joints`); ``used`` then counts every message
whose joints a frame holds.
The ``split_on`` marker's topic entry also holds its ``clock`` and ``clock_note`` (how a
marker without capture stamps was placed on the header clock).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from frtc_data.convert.grid import NS
from frtc_data.convert.joints import MergedValues
from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.plan import EpisodePlan, InputPlan
from frtc_data.convert.scan import Scan, SourceRef, TopicScan, source_refs
from frtc_data.readers.splits import part_names

MAX_SKEW_SPREAD_MS = 500.0
"""Header-clock streams whose median capture-minus-log skews differ by more are warned of."""


def input_report(
    path: str,
    scan: Scan,
    plan: InputPlan,
    mapping: MappingSpec,
    stats: dict[str, int] | None = None,
    *,
    parts: list[str] | None = None,
) -> dict[str, Any]:
    """Per-input section: episodes (unnumbered), dropped episodes, message accounting;
    ``stats`` are pass 2's counters (decoded images, reorder-buffer high-water mark);
    ``parts``: the files of a split ROS1 bag read as the one input ``path`` (its first)."""
    episodes = [_episode(path, e, scan, mapping) for e in plan.episodes if not e.dropped]
    dropped = [
        {"input": path, "position": e.position, "frames": e.frames, "reason": e.dropped}
        for e in plan.episodes
        if e.dropped
    ]
    return {
        "episodes": episodes,
        "dropped_episodes": dropped,
        "input": {
            "path": path,
            **({"parts": parts} if parts else {}),
            "salvage": scan.salvage,
            "gaps": [
                {"from_ns": a, "to_ns": b, "seconds": round((b - a) / NS, 6)} for a, b in plan.gaps
            ],
            **(stats or {}),
            "topics": _accounting(scan, plan, mapping),
        },
    }


def combine(output: str, mapping: MappingSpec, parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Merge sections (in input order) and number the episodes.

    A section is one input's (``"input"``) or a whole report of several (``"inputs"``).
    """
    episodes = [e for p in parts for e in p["episodes"]]
    for index, episode in enumerate(episodes):
        episode["index"] = index
    inputs = [i for p in parts for i in (p["inputs"] if "inputs" in p else [p["input"]])]
    topics = [t for i in inputs for t in i["topics"].values()]
    return {
        "output": output,
        "fps": mapping.fps,
        "robot_type": mapping.robot_type,
        "clock": mapping.clock,
        "on_stale": mapping.on_stale,
        "max_gap_s": mapping.max_gap_s if math.isfinite(mapping.max_gap_s) else None,
        "episodes": episodes,
        "dropped_episodes": [d for p in parts for d in p["dropped_episodes"]],
        "inputs": inputs,
        "totals": {
            "episodes": len(episodes),
            "frames": sum(e["frames"] for e in episodes),
            "stale_ticks": sum(e["stale_ticks"] for e in episodes),
            "messages": sum(t["messages"] for t in topics),
            "used": sum(t["used"] for t in topics),
            "unused": sum(sum(t["unused"].values()) for t in topics),
            "nonfinite_values": _sum_counts(e["nonfinite_values"] for e in episodes),
        },
    }


def _sum_counts(counts: Iterable[dict[str, int]]) -> dict[str, int]:
    """Key-wise sum of ``{key: count}`` dicts."""
    out: dict[str, int] = {}
    for part in counts:
        for key, n in part.items():
            out[key] = out.get(key, 0) + n
    return out


def write_report(report: dict[str, Any], path: Path) -> None:
    """Write the report as indented JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")


def summary(report: dict[str, Any]) -> str:
    """A short terminal summary of a report."""
    t = report["totals"]
    lines = [
        f"wrote {report['output']}: {t['episodes']} episodes, {t['frames']} frames at "
        f"{report['fps']} fps; {t['used']} of {t['messages']} mapped messages used, "
        f"{t['stale_ticks']} stale ticks (on_stale: {report['on_stale']})"
    ]
    for ep in report["episodes"]:
        lines.append(
            f"  episode {ep['index']}: {ep['frames']} frames, {ep['duration_s']:.2f} s, "
            f"{ep['stale_ticks']} stale ticks  <- {ep['input']}"
        )
        for s in ep["streams"]:
            skew = s["skew_ms"]
            skew_txt = f", skew {skew['median']:+.1f} ms" if skew else ""
            note = f" ({s['clock_note']})" if s["clock_note"] else ""
            lines.append(
                f"    {s['feature']:<28} {s['topic']:<32} {s['rate_hz']:7.1f} Hz  "
                f"clock {s['clock']}{note}{skew_txt}, stale {s['stale_ticks']}"
            )
            if s.get("joint_sets"):
                lines.append(f"      {s['joint_sets']['note']}")
    for d in report["dropped_episodes"]:
        lines.append(f"  dropped {d['input']} episode {d['position']}: {d['reason']}")
    lines.extend(_warnings(report))
    for inp in report["inputs"]:
        if inp.get("parts"):
            lines.append(
                f"  joined {inp['path']}: one recording split in {len(inp['parts'])} parts "
                f"({part_names([Path(p) for p in inp['parts']])})"
            )
        if inp["salvage"].get("damaged"):
            s = inp["salvage"]
            lines.append(
                f"  salvaged {inp['path']}: {s['messages_recovered']} messages recovered "
                f"({s['detail']})"
            )
    return "\n".join(lines)


def _warnings(report: dict[str, Any]) -> list[str]:
    """Summary lines for messages left out without a stamp and for non-finite values."""
    lines = []
    for inp in report["inputs"]:
        for topic in inp["topics"].values():
            n, first = topic["unused"].get("undecodable", 0), topic.get("first_undecodable")
            if n and first:
                sec, nsec = divmod(first["log_time_ns"], NS)
                lines.append(
                    f"  warning: {inp['path']}: {topic['topic']}: {n} of {topic['messages']} "
                    "image messages cannot be decoded and were dropped (a tick that would take "
                    "one takes the camera's latest decodable frame before it); the first: "
                    f"message {first['message']} (log time {sec}.{nsec:09d} s): {first['reason']}"
                )
            n = topic["unused"]["no_capture_stamp"]
            if n:
                lines.append(
                    f"  warning: {inp['path']}: {topic['topic']}: {n} of {topic['messages']} "
                    "messages have no capture stamp (zero or none) and were left out "
                    "(the stream keeps clock: header)"
                )
    for inp in report["inputs"]:
        parts = [e for e in report["episodes"] if e["input"] == inp["path"]]
        for gap in inp.get("gaps", ()):
            after = next((e for e in parts if e["start_ns"] >= gap["to_ns"]), None)
            cut = f"; episode {after['index']} starts after it" if after else ""
            lines.append(
                f"  warning: {inp['path']}: no mapped stream has a message for "
                f"{gap['seconds']:.3f} s from {gap['from_ns'] / NS:.3f} s (a paused recording "
                f"or a clock that stepped ahead; longer than max_gap {report['max_gap_s']} "
                f"s): the episode is split there{cut}"
            )
    lines.extend(_skew_warnings(report))
    episodes = len(report["episodes"])
    for key, n in report["totals"]["nonfinite_values"].items():
        hit = sum(1 for e in report["episodes"] if e["nonfinite_values"].get(key))
        lines.append(
            f"  warning: {key}: {n} non-finite values (NaN/inf) in {hit} of {episodes} episodes, "
            "written as recorded; its meta/stats.json entries are not finite"
        )
    return lines


def _skew_warnings(report: dict[str, Any]) -> list[str]:
    """One line per input whose header-clock streams' capture-minus-log skews differ by more
    than :data:`MAX_SKEW_SPREAD_MS`: publishers on computers whose clocks disagree (no time
    sync), so streams that happened together are put on the grid that far apart."""
    lines = []
    for inp in report["inputs"]:
        first = next((e for e in report["episodes"] if e["input"] == inp["path"]), None)
        skews = {
            s["topic"]: s["skew_ms"]["median"]
            for s in (first or {}).get("streams", ())
            if s["clock"] == "header" and s["skew_ms"] and not s["latched"]
        }
        if len(skews) < 2:
            continue
        low, high = min(skews, key=skews.__getitem__), max(skews, key=skews.__getitem__)
        spread = skews[high] - skews[low]
        if spread > MAX_SKEW_SPREAD_MS:
            lines.append(
                f"  warning: {inp['path']}: the header stamps of {high} run "
                f"{spread / 1000:.3f} s ahead of {low}'s, compared with their log times "
                f"(median skew {skews[high]:+.1f} ms vs {skews[low]:+.1f} ms): the publishers' "
                "clocks may disagree (computers without time sync), and the streams are "
                "aligned on those stamps; sync the clocks, or convert with clock: log"
            )
    return lines


def _episode(path: str, e: EpisodePlan, scan: Scan, mapping: MappingSpec) -> dict[str, Any]:
    lo, _ = e.pad
    streams = []
    for ref in source_refs(mapping):
        topic = scan.topics[ref.source.stream]
        assert topic.times is not None
        inside = _count_between(topic.times.sorted, int(e.ticks[0]), int(e.ticks[-1]))
        span = (e.ticks[-1] - e.ticks[0]) / NS
        streams.append(
            {
                "feature": ref.feature,
                "topic": topic.name,
                "msgtype": topic.msgtype,
                "latched": ref.source.latched,
                "clock": topic.clock,
                "clock_note": topic.clock_note,
                "samples": inside,
                "rate_hz": round(inside / span, 3) if span > 0 else 0.0,
                "skew_ms": topic.skew_ms(),
                "stale_ticks": e.stale[ref],
                "used": int(_sources(scan, ref, e.picks[ref][lo : lo + e.frames]).size),
                "unstamped": topic.unstamped,
                "joint_sets": merged.report() if (merged := _merged(scan, ref)) else None,
            }
        )
    return {
        "input": path,
        "position": e.position,
        "task": e.task,
        "frames": e.frames,
        "duration_s": round(e.frames / mapping.fps, 6),
        "span_s": round(e.span_s, 6),
        "start_ns": int(e.ticks[0]),
        "stale_ticks": e.stale_any,
        "after_gap_s": round(e.after_gap_ns / NS, 6) if e.after_gap_ns else None,
        "streams": streams,
        "nonfinite_values": dict(e.nonfinite),
    }


def _merged(scan: Scan, ref: SourceRef) -> MergedValues | None:
    value = scan.values.get(ref)
    return value.merged if value is not None else None


def _sources(scan: Scan, ref: SourceRef, picks: np.ndarray) -> np.ndarray:
    """The messages (log indices, unique) whose values the ticks ``picks`` of ``ref`` hold:
    the picked ones, or for a merged topic each joint's own."""
    merged = _merged(scan, ref)
    return np.unique(picks) if merged is None else merged.sources(picks)


def _count_between(sorted_stamps: np.ndarray, lo: int, hi: int) -> int:
    a = np.searchsorted(sorted_stamps, lo, side="left")
    b = np.searchsorted(sorted_stamps, hi, side="right")
    return int(b - a)


def _accounting(scan: Scan, plan: InputPlan, mapping: MappingSpec) -> dict[str, dict[str, Any]]:
    """Per topic: messages, used, and why the rest were not used."""
    refs = source_refs(mapping)
    kept = [e for e in plan.episodes if not e.dropped]
    out = {}
    for name, topic in scan.topics.items():
        used = np.zeros(topic.count, dtype=bool)
        for e in kept:
            for ref in refs:
                if ref.source.stream == name:
                    used[_sources(scan, ref, e.picks[ref])] = True
        if mapping.episodes is not None and name == mapping.episodes.split_on:
            used[:] = _markers_used(topic, plan)
        out[name] = {
            "topic": topic.name,
            "messages": topic.count,
            "used": int(used.sum()),
            "unused": _why_unused(topic, plan, ~used),
        }
        if topic.bad:
            first = min(topic.bad)
            out[name]["first_undecodable"] = {
                "message": first,
                "log_time_ns": int(topic.log_ns[first]),
                "reason": topic.bad[first],
            }
        if mapping.episodes is not None and name == mapping.episodes.split_on:
            out[name] |= {"clock": topic.clock, "clock_note": topic.clock_note}
    return out


def _markers_used(topic: TopicScan, plan: InputPlan) -> np.ndarray:
    """A marker is used when the episode it starts is written."""
    assert topic.times is not None
    used = np.zeros(topic.count, dtype=bool)
    for e in plan.episodes:  # a gap may cut a marker's segment into several episodes
        if e.segment < topic.times.order.size and not e.dropped:
            used[topic.times.order[e.segment]] = True
    return used


def _why_unused(topic: TopicScan, plan: InputPlan, unused: np.ndarray) -> dict[str, int]:
    assert topic.times is not None
    on_clock = topic.times.placed()
    bad = np.zeros(unused.shape, dtype=bool)
    bad[list(topic.bad)] = True
    unused = unused & ~bad  # never used: a tick that would take one takes an older frame
    stamps = topic.times.stamps[unused & on_clock]
    why = {
        "no_capture_stamp": int((unused & ~on_clock).sum()),
        "undecodable": int(bad.sum()),
        "superseded": 0,
        "before_first_tick": 0,
        "after_last_tick": 0,
        "between_episodes": 0,
        "dropped_episodes": 0,
    }
    kept = [e for e in plan.episodes if not e.dropped and e.frames]
    placed = np.zeros(stamps.shape, dtype=bool)
    for e in plan.episodes:
        if e.dropped:
            inside = (stamps >= e.window[0]) & (stamps < e.window[1]) & ~placed
            why["dropped_episodes"] += int(inside.sum())
            placed |= inside
    for e in kept:
        inside = (stamps >= e.ticks[0]) & (stamps <= e.ticks[-1]) & ~placed
        why["superseded"] += int(inside.sum())
        placed |= inside
    if kept:
        first, last = kept[0].ticks[0], kept[-1].ticks[-1]
        why["before_first_tick"] = int((~placed & (stamps < first)).sum())
        why["after_last_tick"] = int((~placed & (stamps > last)).sum())
        why["between_episodes"] = int(stamps.size - placed.sum()) - (
            why["before_first_tick"] + why["after_last_tick"]
        )
    else:
        why["dropped_episodes"] += int((~placed).sum())
    return why
