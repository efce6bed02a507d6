"""The converter: recordings + mapping -> one LeRobot dataset and a report.

:func:`convert` runs the inputs one after the other
(:func:`~frtc_data.convert.sequential.convert_sequential`) or, with ``workers > 1``, in
parallel processes whose temporary datasets LeRobot's ``aggregate_datasets`` merges
(:mod:`~frtc_data.convert.parallel`). Imports go one way: ``pipeline`` -> ``parallel`` ->
``sequential``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from frtc_data.convert.mapping import MappingSpec
from frtc_data.convert.parallel import convert_parallel
from frtc_data.convert.sequential import ConvertOptions, NoEpisodesError, convert_sequential
from frtc_data.errors import FrtcUserError

__all__ = ["ConvertOptions", "NoEpisodesError", "convert"]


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
    if options.workers > 1 and len(inputs) > 1:
        return convert_parallel(inputs, mapping, output, options)
    return convert_sequential(inputs, mapping, output, options)
