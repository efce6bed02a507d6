"""Frame assembly: LeRobot feature specs and per-episode numeric columns from pass-1 values."""

from __future__ import annotations

from typing import Any

import numpy as np

from frtc_data.convert.mapping import Feature, MappingSpec
from frtc_data.convert.plan import EpisodePlan
from frtc_data.convert.scan import Scan, SourceRef
from frtc_data.convert.sink import video_feature
from frtc_data.errors import MappingError


def feature_refs(feature: Feature) -> list[SourceRef]:
    """The feature's sources as :class:`SourceRef` (same identity as in the scan)."""
    return [SourceRef(feature.key, i, s) for i, s in enumerate(feature.sources)]


def is_image_feature(feature: Feature, scan: Scan) -> bool:
    """True when the feature's (single) source is an image topic."""
    return bool(feature.sources) and scan.topics[feature.sources[0].stream].image


def lerobot_features(mapping: MappingSpec, scan: Scan) -> dict[str, dict[str, Any]]:
    """The LeRobot features dict: cameras as video ``(h, w, 3)`` (depth ``(h, w, 1)``),
    vectors as float32 ``(n,)`` with per-value names."""
    out: dict[str, dict[str, Any]] = {}
    for feat in mapping.features:
        if feat.derived is not None:
            continue
        if is_image_feature(feat, scan):
            info = scan.images[feature_refs(feat)[0]]
            out[feat.key] = video_feature(info.shape[0], info.shape[1], depth=info.depth)
            continue
        names = _feature_names(feat, scan)
        _check_relative_widths(feat, mapping, scan)
        out[feat.key] = {"dtype": "float32", "shape": (len(names),), "names": names}
    for feat in mapping.features:
        if feat.derived is not None:
            base = out[feat.derived.from_feature]
            out[feat.key] = {**base, "names": list(base["names"])}
    return out


def _check_relative_widths(feature: Feature, mapping: MappingSpec, scan: Scan) -> None:
    """A ``relative_to`` source must be matched value by value to the feature it is relative
    to (:func:`relative_columns` raises when it cannot be)."""
    for ref in feature_refs(feature):
        if ref.source.relative_to is not None:
            relative_columns(ref, mapping, scan)


def relative_columns(ref: SourceRef, mapping: MappingSpec, scan: Scan) -> np.ndarray:
    """Which of the ``relative_to`` feature's values each of ``ref``'s values is taken from
    -> intp ``[n]``.

    By name where the names allow it: a leader and a follower that list the same joints in
    other orders (common across drivers), or a source naming a subset of the base's values
    (the arm joints of a state that ends with a gripper on its own topic), are matched joint
    by joint. Otherwise by position, which needs equal widths. A base whose sources repeat
    names (two arms of one model: both ``j1 .. gripper``) is matched source by source: the
    feature's k-th source relative to it takes the base's k-th source.
    """
    base_key = ref.source.relative_to
    assert base_key is not None
    blocks = [scan.values[r].names for r in feature_refs(mapping.feature(base_key))]
    base = [n for names in blocks for n in names]
    peers = [
        r for r in feature_refs(mapping.feature(ref.feature)) if r.source.relative_to == base_key
    ]
    if len(set(base)) < len(base) and len(peers) == len(blocks) > 1:
        k = peers.index(ref)
        offset = sum(len(names) for names in blocks[:k])
        names = scan.values[ref].names
        return offset + _matched_columns(ref, names, blocks[k], f"{base_key}[{k}]")
    return _matched_columns(ref, scan.values[ref].names, base, base_key)


def _matched_columns(
    ref: SourceRef, names: list[str], base: list[str], base_key: str
) -> np.ndarray:
    """:func:`relative_columns` of ``ref`` (value names ``names``) against the value names
    ``base`` of ``base_key``."""
    unique = len(set(names)) == len(names) and len(set(base)) == len(base)
    if unique and set(names) <= set(base) and names != base:
        return np.asarray([base.index(n) for n in names], dtype=np.intp)
    if len(base) != len(names):
        raise MappingError(
            f"features.{ref.feature}: relative_to '{base_key}' has {len(base)} values but "
            f"{ref.label} has {len(names)}, and its names ({', '.join(names[:4])}"
            f"{', ...' if len(names) > 4 else ''}) are not all among the base's; make them "
            "match with select: [...]"
        )
    moved = [n for i, n in enumerate(names) if n in base and base.index(n) != i] if unique else []
    if moved:
        raise MappingError(
            f"features.{ref.feature}: {ref.label} and relative_to '{base_key}' both name "
            f"'{moved[0]}' but at different positions, while their other names differ; "
            "select the same values by name on both sides"
        )
    return np.arange(len(base), dtype=np.intp)


def _feature_names(feature: Feature, scan: Scan) -> list[str]:
    """Concatenated value names; prefixed by topic when two sources repeat a name."""
    per_source = [(ref.source.stream, scan.values[ref].names) for ref in feature_refs(feature)]
    flat = [n for _, names in per_source for n in names]
    if len(set(flat)) == len(flat):
        return flat
    return [f"{topic}:{n}" for topic, names in per_source for n in names]


def numeric_columns(
    episode: EpisodePlan, mapping: MappingSpec, scan: Scan
) -> dict[str, np.ndarray]:
    """Per numeric feature, its values at the episode's frames -> float32 ``[F, n]``."""
    lo, _ = episode.pad
    count = episode.frames
    parts: dict[str, list[np.ndarray]] = {}  # per feature read from sources: [G, n_i] each
    for feat in mapping.features:
        if feat.derived is None and not is_image_feature(feat, scan):
            parts[feat.key] = [
                scan.values[ref].values[episode.picks[ref]].astype(np.float64)
                for ref in feature_refs(feat)
            ]
    full: dict[str, np.ndarray] = {}
    for key, values in parts.items():
        relative = [
            v
            if ref.source.relative_to is None
            else v
            - np.concatenate(parts[ref.source.relative_to], axis=1)[
                :, relative_columns(ref, mapping, scan)
            ]
            for ref, v in zip(feature_refs(mapping.feature(key)), values, strict=True)
        ]  # relative_to: the difference in float64, before the dataset's float32 rounding
        full[key] = np.concatenate(relative, axis=1).astype(np.float32)
    cols = {key: grid_values[lo : lo + count] for key, grid_values in full.items()}
    for feat in mapping.features:
        if feat.derived is not None:
            start = lo + feat.derived.shift
            cols[feat.key] = full[feat.derived.from_feature][start : start + count]
    return cols


def nonfinite_counts(columns: dict[str, np.ndarray]) -> dict[str, int]:
    """Per numeric feature (values ``[F, n]``), how many values are NaN or inf; only nonzero."""
    counts = {key: int(col.size - np.isfinite(col).sum()) for key, col in columns.items()}
    return {key: n for key, n in counts.items() if n}
