"""Parts chosen by name: unknown names, missing modules and the lazy import."""

from __future__ import annotations

import pytest

from frtc_data.encoders.base import build_encoder, encoder_names
from frtc_data.errors import FrtcUserError
from frtc_data.registry import LazyRegistry
from frtc_train.policies.base import build_policy, policy_names


def test_unknown_encoder_names_the_nearest_and_the_choices() -> None:
    with pytest.raises(FrtcUserError, match=r"unknown encoder 'pixel' \(did you mean 'pixels'"):
        build_encoder("pixel")
    assert encoder_names() == ["demo", "pi05", "pixels", "smolvla"]


def test_unknown_policy_backend_lists_the_backends(tmp_path) -> None:
    with pytest.raises(FrtcUserError, match="choose one of demo, pi05, smolvla"):
        build_policy("smolvlm", tmp_path)
    assert policy_names() == ["demo", "pi05", "smolvla"]


def test_a_registered_name_is_built_after_its_module_is_imported() -> None:
    encoder = build_encoder("pixels")
    assert encoder.grid == (8, 8) and encoder.dim == 3 * 4 * 4


def test_missing_module_and_silent_module_are_user_errors() -> None:
    registry: LazyRegistry[int] = LazyRegistry(
        "widget", {"gone": "frtc_data.no_such_module", "silent": "frtc_data.errors"}
    )
    with pytest.raises(FrtcUserError, match="not available in this install"):
        registry.get("gone")
    with pytest.raises(FrtcUserError, match="does not register the widget 'silent'"):
        registry.get("silent")
    registry.register("silent")(7)
    assert registry.get("silent") == 7
