"""Open a cache and check it belongs to a dataset and an encoder."""

from __future__ import annotations

from pathlib import Path

from frtc_data.cache.fingerprint import dataset_fingerprint
from frtc_data.cache.format import LatentCache
from frtc_data.encoders.identity import EncoderIdentity


def open_cache(
    root: str | Path,
    *,
    dataset: str | Path | None = None,
    encoder: EncoderIdentity | None = None,
    require_complete: bool = True,
) -> LatentCache:
    """:class:`LatentCache` at ``root``, refused (FrtcUserError) unless it was built from the
    LeRobot dataset at ``dataset`` and with ``encoder`` (each check skipped when None)."""
    cache = LatentCache(root, require_complete=require_complete)
    fingerprint = dataset_fingerprint(dataset) if dataset is not None else None
    cache.require_match(dataset_fingerprint=fingerprint, encoder=encoder)
    return cache
