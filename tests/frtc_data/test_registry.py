"""Parts chosen by name: unknown names, missing modules and the lazy import."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


# a registered part's module, and the heavy libraries the LeRobot backends load
BACKEND_MODULES = [
    "frtc_data.encoders.pixels", "frtc_data.encoders.demo", "frtc_data.encoders.smolvla",
    "frtc_data.encoders.pi05", "frtc_train.policies.demo_policy.model",
    "frtc_train.policies.smolvla", "frtc_train.policies.pi05", "frtc_train.adapter.task",
    "frtc_train.policies.demo_policy.task",
]  # fmt: skip
HEAVY = ["lerobot", "transformers"]
PROBE = f"""
import json, sys
watched = {BACKEND_MODULES + HEAVY!r}
stages = {{}}
def seen(stage):
    stages[stage] = [m for m in watched if m in sys.modules]
from frtc_data.encoders.base import build_encoder, encoder_names
from frtc_train.policies.base import POLICIES, build_policy, policy_names
from frtc_train.recipe.kinds import task_kinds
names = encoder_names() + policy_names() + task_kinds()
seen("listed")
build_encoder("pixels")
seen("pixels")
POLICIES.get("smolvla")
seen("smolvla")
if len(sys.argv) > 1:
    build_policy("smolvla", sys.argv[1], device="cpu", task="pick up the cube")
    seen("built")
print(json.dumps({{"names": names, "stages": stages}}))
"""


def _probe(*argv: str) -> dict:
    """Run ``PROBE`` in a fresh interpreter: which watched modules each stage had imported."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_listing_names_imports_no_backend_and_a_name_imports_only_its_module() -> None:
    probe = _probe()
    assert probe["names"] == ["demo", "pi05", "pixels", "smolvla", "demo", "pi05", "smolvla",
                              "adapter", "policy"]  # fmt: skip
    stages = probe["stages"]
    assert stages["listed"] == []  # no backend module, no LeRobot, no transformers
    assert stages["pixels"] == ["frtc_data.encoders.pixels"]
    assert "frtc_train.policies.smolvla" in stages["smolvla"]
    assert not {"frtc_data.encoders.pi05", "frtc_train.policies.pi05"} & set(stages["smolvla"])
    assert not {"frtc_train.adapter.task", "frtc_train.policies.demo_policy.task"} & set(
        stages["smolvla"]
    )


@pytest.mark.slow
def test_lerobot_is_imported_only_once_a_lerobot_backend_is_built(tmp_path: Path) -> None:
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    checkpoint = build_tiny_smolvla(tmp_path / "smolvla" / "pretrained_model")
    stages = _probe(str(checkpoint))["stages"]
    for stage in ("listed", "pixels"):
        assert not set(HEAVY) & set(stages[stage]), stage
    assert set(HEAVY) <= set(stages["built"])  # the probe does see LeRobot when it is loaded
