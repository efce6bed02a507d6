"""The converter: recordings + mapping -> one LeRobot dataset and a report.

:func:`convert` runs the inputs one after the other
(:func:`~frtc_data.convert.sequential.convert_sequential`) or, with ``workers > 1``, in
parallel processes whose temporary datasets LeRobot's ``aggregate_datasets`` merges
(:mod:`~frtc_data.convert.parallel`). Imports go one way: ``pipeline`` -> ``parallel`` ->
``sequential``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.parallel import convert_parallel
from frtc_data.convert.sequential import ConvertOptions, NoEpisodesError, convert_sequential
from frtc_data.errors import FrtcUserError

__all__ = ["ConvertOptions", "NoEpisodesError", "check_inputs", "convert", "join_split_bags"]

_GLOB_CHARS = frozenset("*?[")


def convert(
    inputs: Sequence[Path], mapping: MappingSpec, output: Path, options: ConvertOptions
) -> dict[str, Any]:
    """Convert ``inputs`` (one or more episodes each) into the dataset at ``output``.

    Returns the report (see :mod:`~frtc_data.convert.report`). Nothing is left at ``output``
    when a run fails.
    """
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise FrtcUserError("no INPUT given: name one or more recordings to convert")
    check_inputs(inputs, must_exist=options.opener is None)
    if options.opener is None:
        inputs, options = join_split_bags(inputs, options)
    if options.workers > 1 and len(inputs) > 1:
        return convert_parallel(inputs, mapping, output, options)
    return convert_sequential(inputs, mapping, output, options)


def join_split_bags(
    inputs: Sequence[Path], options: ConvertOptions
) -> tuple[list[Path], ConvertOptions]:
    """The inputs with the parts of each split ROS1 bag (:mod:`frtc_data.readers.splits`)
    replaced by its first part, and the options that read that part as all of them."""
    from frtc_data.readers.splits import split_groups

    groups = split_groups(inputs, salvage=options.salvage)
    splits = {g[0]: g for g in groups if len(g) > 1}
    if not splits:
        return list(inputs), options
    return [g[0] for g in groups], replace(options, splits={**options.splits, **splits})


def check_inputs(inputs: Sequence[Path], *, must_exist: bool = True) -> None:
    """Refuse, before anything is converted, an input that does not exist (an unmatched shell
    glob is passed on as it is) and a recording named twice (it would be two equal episodes)."""
    seen: dict[Path, Path] = {}  # resolved path -> as given
    holders: dict[Path, Path] = {}  # every folder above an input -> that input, as given
    for path in inputs:
        if must_exist and not (path.exists() or path.is_symlink()):
            if _GLOB_CHARS & set(str(path)):
                raise FrtcUserError(
                    f"input {path} does not exist: no file matches this pattern (the shell "
                    "passes a pattern that matches nothing on as it is); check the folder and "
                    "the pattern"
                )
            raise FrtcUserError(f"input {path} does not exist: check the path")
        real = path.expanduser().resolve()
        if real in seen:
            also = "" if seen[real] == path else f" (also as {seen[real]})"
            raise FrtcUserError(
                f"input {path} is given twice{also}: it would become two identical episodes; "
                "name each recording once"
            )
        outer = next((seen[p] for p in real.parents if p in seen), None)
        inner = holders.get(real)
        if outer is not None or inner is not None:
            inside, holder = (path, outer) if outer is not None else (inner, path)
            raise FrtcUserError(
                f"input {inside} is inside input {holder}: the same recording twice; name the "
                "rosbag2 folder or its storage file, not both"
            )
        seen[real] = path
        for parent in real.parents:
            holders.setdefault(parent, path)
