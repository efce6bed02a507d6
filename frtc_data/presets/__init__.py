"""Mapping presets for common rigs: every ``<name>.yaml`` in this folder is preset ``<name>``.

``--preset NAME`` alone uses the preset as the mapping. With ``--mapping M.yaml`` as well, the
file is laid over the preset: its top-level keys replace the preset's, except ``features``,
which is merged key by key (a feature in the file replaces the preset's feature of that name;
``feature: null`` removes it). The merged result is validated like any mapping file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from frtc_data.convert.mapping import MappingSpec, load_mapping, parse_mapping, read_mapping_yaml
from frtc_data.errors import MappingError, did_you_mean

PRESET_DIR = Path(__file__).resolve().parent


def preset_names() -> list[str]:
    """Names of the installed presets (file names without ``.yaml``), sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def preset_path(name: str) -> Path:
    """The YAML file of preset ``name``; an unknown name fails listing the known ones."""
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        names = preset_names()
        hint = did_you_mean(name, names) or f" (presets: {', '.join(names) or 'none'})"
        raise MappingError(f"unknown preset '{name}'{hint}")
    return path


def load_preset(name: str) -> dict[str, Any]:
    """The preset's raw mapping (plain dicts/lists)."""
    return read_mapping_yaml(preset_path(name))


def overlay(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``: top-level keys replace, ``features`` merge (``null`` removes)."""
    merged = {**base, **{k: v for k, v in top.items() if k != "features"}}
    features = dict(base.get("features") or {})
    top_features = top.get("features")
    if top_features is not None:
        if not isinstance(top_features, dict):
            raise MappingError("features in --mapping must be a mapping of feature keys")
        for key, value in top_features.items():
            if value is None:
                features.pop(key, None)
            else:
                features[key] = value
    merged["features"] = features
    return merged


def resolve_mapping(mapping: str | Path | None, preset: str | None) -> MappingSpec:
    """The mapping from ``--mapping`` and/or ``--preset`` (at least one is required)."""
    if preset is None and mapping is None:
        raise MappingError(
            f"give --mapping M.yaml or --preset NAME (presets: {', '.join(preset_names())})"
        )
    if preset is None:
        assert mapping is not None
        return load_mapping(mapping)
    base = load_preset(preset)
    if mapping is None:
        return parse_mapping(base, origin=f"preset {preset}")
    top = read_mapping_yaml(Path(mapping))
    return parse_mapping(overlay(base, top), origin=f"{mapping} (over preset {preset})")
