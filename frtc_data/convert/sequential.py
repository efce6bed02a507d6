"""Convert recordings one after the other into one LeRobot dataset (the converter's core).

Per input: pass 1 (:mod:`~frtc_data.convert.scan`) reads times and numeric values, the plan
(:mod:`~frtc_data.convert.plan`) puts episodes on the grid, pass 2
(:mod:`~frtc_data.convert.write`) decodes the selected images and writes frames in tick order
through :class:`~frtc_data.convert.sink.DatasetSink`. :mod:`~frtc_data.convert.parallel` runs
this in worker processes; :func:`frtc_data.convert.pipeline.convert` picks one or the other.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from frtc_data.convert.frames import lerobot_features
from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.plan import apply_stale_policy, plan_input
from frtc_data.convert.report import combine, input_report
from frtc_data.convert.scan import scan_recording
from frtc_data.convert.sink import DatasetSink
from frtc_data.convert.write import write_input
from frtc_data.errors import FrtcUserError, MappingError
from frtc_data.video import quiet_ffmpeg


class NoEpisodesError(FrtcUserError):
    """Every episode was empty or dropped; ``report`` says why."""

    def __init__(self, message: str, report: dict[str, Any]) -> None:
        super().__init__(message)
        self.report = report

    def __reduce__(self) -> tuple[type, tuple[str, dict[str, Any]]]:
        return (type(self), (str(self), self.report))


@dataclass(frozen=True)
class ConvertOptions:
    """How to convert (everything but the inputs, mapping and output)."""

    overwrite: bool = False  # replace an existing output dataset
    salvage: bool = False  # convert the readable prefix of damaged recordings
    msg_dirs: tuple[Path, ...] = ()  # folders of user .msg definitions
    workers: int = 1  # inputs converted in parallel processes
    progress: bool = True  # tqdm progress bars on stderr (auto-off when not a terminal)
    sink_args: dict[str, Any] = field(default_factory=dict)  # extra DatasetSink arguments
    opener: Callable[[Path], Any] | None = None  # path -> Recording (None: frtc's readers)
    splits: dict[Path, tuple[Path, ...]] = field(default_factory=dict)  # first part -> parts


def open_input(path: Path, options: ConvertOptions) -> Any:
    """Open a recording with ``options.opener`` or frtc's readers (the parts of a split
    ROS1 bag, named by its first part in ``options.splits``, as one recording)."""
    if options.opener is not None:
        return options.opener(path)
    from frtc_data.readers.open import open_recording
    from frtc_data.readers.splits import open_split_bag

    if path in options.splits:
        return open_split_bag(
            options.splits[path], msg_dirs=options.msg_dirs, salvage=options.salvage
        )

    if not path.exists():
        raise FrtcUserError(f"input {path} does not exist")
    return open_recording(path, msg_dirs=options.msg_dirs, salvage=options.salvage)


def convert_sequential(
    inputs: Sequence[Path], mapping: MappingSpec, output: Path, options: ConvertOptions
) -> dict[str, Any]:
    """Convert ``inputs`` one after the other into one dataset."""
    with quiet_ffmpeg():
        return _convert_sequential(inputs, mapping, output, options)


def _convert_sequential(
    inputs: Sequence[Path], mapping: MappingSpec, output: Path, options: ConvertOptions
) -> dict[str, Any]:
    parts: list[dict[str, Any]] = []
    sink: DatasetSink | None = None
    features: dict[str, Any] | None = None
    try:
        for path in inputs:
            with open_input(path, options) as rec:
                scan = _scan(rec, mapping, path, options)
                plan = plan_input(scan, mapping, str(path))
                apply_stale_policy(plan, mapping, str(path))
                these = lerobot_features(mapping, scan)
                if sink is None:
                    check_video_sizes(these, options.sink_args)
                    features = these
                    sink = DatasetSink(
                        output,
                        fps=mapping.fps,
                        robot_type=mapping.robot_type,
                        features=these,
                        overwrite=options.overwrite,
                        **options.sink_args,
                    )
                else:
                    check_same_features(features or {}, these, inputs[0], path)
                frames = sum(e.frames for e in plan.episodes if not e.dropped)
                with _bar(options, frames, f"write {path.name}", "frame") as bar:
                    stats = write_input(rec, scan, plan, mapping, sink, bar.update, where=str(path))
                split = [str(p) for p in options.splits.get(path, ())]
                parts.append(input_report(str(path), scan, plan, mapping, stats, parts=split))
        assert sink is not None
        report = combine(str(output), mapping, parts)
        if sink.episodes_written == 0:
            reasons = "; ".join(
                f"{Path(d['input']).name} episode {d['position']}: {d['reason']}"
                for d in report["dropped_episodes"][:3]
            )
            raise NoEpisodesError(f"no episode was written to {output}: {reasons}", report)
        sink.finalize()
    except BaseException:
        if sink is not None:
            sink.abort()
        raise
    return report


def _scan(rec: Any, mapping: MappingSpec, path: Path, options: ConvertOptions) -> Any:
    topics = rec.topics()
    total = sum(topics[t].count for t in topics if t in set(_recording_names(mapping, topics)))
    with _bar(options, total, f"scan {path.name}", "msg") as bar:
        return scan_recording(rec, mapping, bar.update)


def _recording_names(mapping: MappingSpec, topics: dict[str, Any]) -> list[str]:
    out = []
    for topic in mapping.topics():
        for name in (topic, "/" + topic.lstrip("/"), topic.lstrip("/")):
            if name in topics:
                out.append(name)
                break
    return out


def _bar(options: ConvertOptions, total: int, desc: str, unit: str) -> tqdm:
    return tqdm(
        total=total, desc=desc, unit=unit, disable=None if options.progress else True, leave=False
    )


MIN_AV1_WIDTH = 32
"""Narrower colour frames crash LeRobot's default encoder (SVT-AV1 dies below ~26 px)."""
MIN_AV1_HEIGHT = 4
"""SVT-AV1 refuses to open for colour frames lower than this."""
MIN_HEVC_SIZE = 16
"""x265 (LeRobot's default depth encoder) refuses frames under 16 px in either dimension."""


def check_video_sizes(features: dict[str, Any], sink_args: dict[str, Any] | None = None) -> None:
    """Refuse cameras too small for the default video encoders (they would stop the run
    with a codec error after the first frame); custom encoders in ``sink_args`` are trusted."""
    sink_args = sink_args or {}
    for key, ft in features.items():
        if ft["dtype"] != "video":
            continue
        h, w, c = tuple(ft["shape"])
        if c == 3 and "rgb_encoder" not in sink_args and w < MIN_AV1_WIDTH:
            raise MappingError(
                f"camera {key} is {w} px wide; the AV1 video encoder needs at least "
                f"{MIN_AV1_WIDTH}: set resize: [{h}, {MIN_AV1_WIDTH}] (or wider) for it"
            )
        if c == 3 and "rgb_encoder" not in sink_args and h < MIN_AV1_HEIGHT:
            raise MappingError(
                f"camera {key} is {h} px high; the AV1 video encoder needs at least "
                f"{MIN_AV1_HEIGHT}: set resize: [{MIN_AV1_HEIGHT}, {w}] (or higher) for it"
            )
        if c == 1 and "depth_encoder" not in sink_args and min(h, w) < MIN_HEVC_SIZE:
            big = [max(h, MIN_HEVC_SIZE), max(w, MIN_HEVC_SIZE)]
            raise MappingError(
                f"depth camera {key} is {h}x{w} px; the HEVC depth video encoder needs at "
                f"least {MIN_HEVC_SIZE}x{MIN_HEVC_SIZE}: set resize: {big} (or larger) for it"
            )


def check_same_features(
    first: dict[str, Any], these: dict[str, Any], first_path: Path, path: Path
) -> None:
    """Every input must give the same feature shapes and names as the first."""
    for key, ft in first.items():
        other = these[key]
        if tuple(other["shape"]) != tuple(ft["shape"]):
            raise MappingError(
                f"feature {key}: {path} gives shape {tuple(other['shape'])} but {first_path} gave "
                f"{tuple(ft['shape'])}; convert them into separate datasets (or use resize/select)"
            )
        if other.get("names") != ft.get("names") and ft["dtype"] != "video":
            raise MappingError(
                f"feature {key}: {path} names its values {other['names'][:4]}... but {first_path} "
                f"{ft['names'][:4]}...; recordings of one dataset must agree (use select by name)"
            )
