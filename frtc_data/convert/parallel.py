"""``--workers N``: convert inputs in parallel processes, then merge with LeRobot's own tool.

Each input becomes its own temporary dataset (a child process runs the sequential converter on
it); :func:`lerobot.datasets.aggregate.aggregate_datasets` then merges them, in input order,
into a temporary folder that is renamed into place. The result has the same episodes, frames
and report as a sequential run. The same merge serves fleets of recordings converted on
different machines: :func:`merge_datasets`.
"""

from __future__ import annotations

import multiprocessing
import shutil
import tempfile
import threading
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from tqdm._monitor import TMonitor

from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.pipeline import NoEpisodesError, convert_sequential
from frtc_data.convert.report import combine
from frtc_data.errors import FrtcUserError


def convert_parallel(
    inputs: Sequence[Path], mapping: MappingSpec, output: Path, options: Any
) -> dict[str, Any]:
    """Convert each input in a worker process, then merge the parts into ``output``."""
    output = Path(output).expanduser().absolute()
    refuse_existing(output, options.overwrite)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output.name}.parts-", dir=output.parent))
    try:
        child = replace(options, workers=1, overwrite=False, progress=False)
        parts = [tmp / f"part-{i:05d}" for i in range(len(inputs))]
        context = _context()
        with ProcessPoolExecutor(max_workers=options.workers, mp_context=context) as pool:
            jobs = [
                pool.submit(_convert_one, path, mapping, part, child)
                for path, part in zip(inputs, parts, strict=True)
            ]
            reports = [job.result() for job in jobs]
        written = [p for p, r in zip(parts, reports, strict=True) if r["totals"]["episodes"]]
        merge_datasets(written, output, overwrite=options.overwrite)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    sections = []
    for report in reports:
        sections.append(
            {
                "episodes": report["episodes"],
                "dropped_episodes": report["dropped_episodes"],
                "input": report["inputs"][0],
            }
        )
    return combine(str(output), mapping, sections)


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
    context.set_forkserver_preload(["frtc_data.convert.pipeline"])
    return context


def _convert_one(path: Path, mapping: MappingSpec, part: Path, options: Any) -> dict[str, Any]:
    try:
        return convert_sequential([path], mapping, part, options)
    except NoEpisodesError as err:
        return err.report


def refuse_existing(output: Path, overwrite: bool) -> None:
    """An existing output needs ``overwrite``, and must then be a LeRobot dataset (or empty)."""
    if not (output.exists() or output.is_symlink()):
        return
    if not overwrite:
        raise FrtcUserError(
            f"output {output} already exists: pass --overwrite to replace it, or choose "
            "another --output"
        )
    if output.is_dir() and any(output.iterdir()) and not (output / "meta" / "info.json").is_file():
        raise FrtcUserError(
            f"refusing to overwrite {output}: it is a non-empty folder that is not a LeRobot "
            "dataset (no meta/info.json); remove it yourself or choose another --output"
        )


def merge_datasets(parts: Sequence[Path], output: Path, *, overwrite: bool = False) -> Path:
    """Merge LeRobot datasets (same fps, robot_type and features) into ``output``, atomically.

    Episodes keep the order of ``parts``. Uses LeRobot 0.6.1's ``aggregate_datasets``.
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    output = Path(output).expanduser().absolute()
    if not parts:
        raise FrtcUserError(f"nothing to merge into {output}: no input produced an episode")
    refuse_existing(output, overwrite)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output.name}.merge-", dir=output.parent))
    try:
        merged = tmp / "dataset"
        try:
            aggregate_datasets(
                repo_ids=[f"frtc/part{i}" for i in range(len(parts))],
                aggr_repo_id="frtc/merged",
                roots=[Path(p) for p in parts],
                aggr_root=merged,
            )
        except ValueError as err:
            raise FrtcUserError(f"cannot merge datasets: {str(err)[:300]}") from err
        if output.exists():
            shutil.rmtree(output)
        merged.rename(output)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return output
