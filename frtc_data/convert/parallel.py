"""``--workers N``: convert inputs in parallel processes, then merge with LeRobot's own tool.

The inputs are cut, in order, into ``N`` contiguous shards of about equal size on disk; each
shard becomes one temporary dataset (a child process runs the sequential converter on it) and
:func:`lerobot.datasets.aggregate.aggregate_datasets` merges the ``N`` datasets, in input order,
into a temporary folder that is renamed into place. The result has the same episodes, frames
and report as a sequential run. (One dataset per input would make the merge copy every
episode's video separately: on 400 short episodes that took longer than converting them.)
The same merge serves fleets of recordings converted on different machines:
:func:`merge_datasets`.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import multiprocessing
import shutil
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from tqdm._monitor import TMonitor

from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.report import combine
from frtc_data.convert.sequential import (
    ConvertOptions,
    NoEpisodesError,
    check_same_features,
    convert_sequential,
)
from frtc_data.convert.sink import check_output
from frtc_data.errors import FrtcUserError
from frtc_data.video import quiet_ffmpeg
from frtc_data.workers import stop_workers


def convert_parallel(
    inputs: Sequence[Path], mapping: MappingSpec, output: Path, options: ConvertOptions
) -> dict[str, Any]:
    """Convert each input in a worker process, then merge the parts into ``output``."""
    output = Path(output).expanduser().absolute()
    check_output(output, options.overwrite)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output.name}.parts-", dir=output.parent))
    try:
        child = replace(options, workers=1, overwrite=False, progress=False)
        shards = contiguous_shards(
            [Path(p) for p in inputs],
            options.workers,
            lambda p: sum(_size_on_disk(q) for q in options.splits.get(p, (p,))),
        )
        parts = [tmp / f"part-{i:05d}" for i in range(len(shards))]
        context = _context()
        pool = ProcessPoolExecutor(max_workers=len(shards), mp_context=context)
        try:
            jobs = [
                pool.submit(_convert_shard, shard, mapping, part, child)
                for shard, part in zip(shards, parts, strict=True)
            ]
            reports = [job.result() for job in jobs]
        except BaseException:
            stop_workers(pool)  # before the parts folder goes: a worker may still write there
            raise
        pool.shutdown()
        kept = [i for i, r in enumerate(reports) if r["totals"]["episodes"]]
        _check_parts_agree([parts[i] for i in kept], [shards[i][0] for i in kept])
        merge_datasets(
            [parts[i] for i in kept], output, overwrite=options.overwrite,
            progress=options.progress,
        )  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return combine(str(output), mapping, reports)


def contiguous_shards(
    inputs: Sequence[Path], count: int, size_of: Callable[[Path], int] | None = None
) -> list[list[Path]]:
    """``inputs`` cut in order into ``min(count, len(inputs))`` non-empty runs of about equal
    bytes (each cut falls at the input boundary nearest to an equal share); ``size_of``: an
    input's bytes (default: on disk; a split bag counts all its parts)."""
    sizes = [max((size_of or _size_on_disk)(p), 1) for p in inputs]
    count = max(1, min(count, len(inputs)))
    total = sum(sizes)
    ends = [sum(sizes[: i + 1]) for i in range(len(sizes))]  # bytes up to and with input i
    cuts, start = [], 0  # cut k: the first input of shard k + 1
    for k in range(1, count):
        due = total * k / count
        lowest, highest = start + 1, len(inputs) - (count - k)  # leave an input for each shard
        cut = min(range(lowest, highest + 1), key=lambda c: abs(ends[c - 1] - due))
        cuts.append(cut)
        start = cut
    bounds = [0, *cuts, len(inputs)]
    return [list(inputs[a:b]) for a, b in itertools.pairwise(bounds)]


def _size_on_disk(path: Path) -> int:
    if path.is_dir():
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    return path.stat().st_size if path.exists() else 0


def _context() -> multiprocessing.context.BaseContext:
    """How workers start: forked from this process while it runs a single thread (no import
    cost; forking a multi-threaded process is unsafe), else from a fork server that imports
    the converter once, else spawned."""
    methods = multiprocessing.get_all_start_methods()
    others = [
        t
        for t in threading.enumerate()
        if t is not threading.main_thread() and not isinstance(t, TMonitor)  # tqdm's, idle
    ]
    if "fork" in methods and not others:
        return multiprocessing.get_context("fork")
    if "forkserver" not in methods:
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["frtc_data.convert.sequential"])
    return context


def _check_parts_agree(parts: Sequence[Path], firsts: Sequence[Path]) -> None:
    """Every part must have the first part's feature shapes and names (a shard's own inputs
    were checked against its first input), with the error a sequential run gives."""
    features = [json.loads((p / "meta" / "info.json").read_text())["features"] for p in parts]
    for these, first in zip(features[1:], firsts[1:], strict=True):
        check_same_features(features[0], these, firsts[0], first)


_SHIFTED_STATS = ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")


def merged_stats(parts: Sequence[Path]) -> dict[str, Any] | None:
    """The dataset-wide stats of ``parts`` merged in order, as a single dataset has them.

    ``aggregate_datasets`` combines the parts' ``meta/stats.json`` as they are, but ``index``
    and ``episode_index`` count from 0 in every part (max index 10 where a single run has 43);
    here they are first shifted by the frames and episodes of the parts before, as LeRobot
    shifts the per-episode stats. None when a part has no stats.
    """
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import load_stats

    stats_list, frames, episodes = [], 0, 0
    for part in parts:
        stats = load_stats(Path(part))
        if stats is None:
            return None
        for name, offset in (("index", frames), ("episode_index", episodes)):
            for key in _SHIFTED_STATS:
                if key in stats.get(name, {}):
                    stats[name][key] = stats[name][key] + offset
        stats_list.append(stats)
        info = json.loads((Path(part) / "meta" / "info.json").read_text())
        frames += int(info["total_frames"])
        episodes += int(info["total_episodes"])
    return aggregate_stats(stats_list)


def _convert_shard(
    paths: list[Path], mapping: MappingSpec, part: Path, options: ConvertOptions
) -> dict[str, Any]:
    try:
        return convert_sequential(paths, mapping, part, options)
    except NoEpisodesError as err:
        return err.report


@contextlib.contextmanager
def _progress_shown(shown: bool) -> Iterator[None]:
    """Hide what LeRobot writes to stderr (its progress bars) unless ``shown``; if the block
    fails, what it wrote is passed on, so nothing that explains the failure is lost."""
    if shown:
        yield
        return
    held = io.StringIO()
    try:
        with contextlib.redirect_stderr(held):
            yield
    except BaseException:
        sys.stderr.write(held.getvalue())
        raise


def merge_datasets(
    parts: Sequence[Path], output: Path, *, overwrite: bool = False, progress: bool = True
) -> Path:
    """Merge LeRobot datasets (same fps, robot_type and features) into ``output``, atomically.

    Episodes keep the order of ``parts``. Uses LeRobot 0.6.1's ``aggregate_datasets``, whose
    progress bars are hidden when ``progress`` is False (``convert --quiet``).
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    output = Path(output).expanduser().absolute()
    if not parts:
        raise FrtcUserError(f"nothing to merge into {output}: no input produced an episode")
    check_output(output, overwrite)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output.name}.merge-", dir=output.parent))
    try:
        merged = tmp / "dataset"
        try:
            with quiet_ffmpeg(), _progress_shown(progress):  # ffmpeg: a line per file it muxes
                aggregate_datasets(
                    repo_ids=[f"frtc/part{i}" for i in range(len(parts))],
                    aggr_repo_id="frtc/merged",
                    roots=[Path(p) for p in parts],
                    aggr_root=merged,
                )
        except ValueError as err:
            raise FrtcUserError(f"cannot merge datasets: {str(err)[:300]}") from err
        stats = merged_stats(parts)
        if stats is not None:
            from lerobot.datasets.io_utils import write_stats

            write_stats(stats, merged)
        if output.exists():
            shutil.rmtree(output)
        merged.rename(output)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return output
