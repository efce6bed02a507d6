"""Adapter folders from other versions and tools, and adapters cast to another precision."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import load_file, save_file

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import FutureRTCAdapter
from frtc_train.adapter.model import CONFIG_FILE, WEIGHTS_FILE
from tests.fixtures.validation_factory import CAMERAS, DIM, GRID, identity_adapter

T = GRID[0] * GRID[1]


def _edited(root: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    """An exported toy adapter whose ``adapter_config.json`` config map ``edit`` changed."""
    folder = identity_adapter().save_pretrained(root / "adapter")
    meta = json.loads((folder / CONFIG_FILE).read_text())
    edit(meta["config"])
    (folder / CONFIG_FILE).write_text(json.dumps(meta))
    return folder


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c["cameras"][0].update(grid=[4.0, 4.0]),
         r"camera 'observation.images.scene' has grid \[4.0, 4.0\] .* two whole numbers"),
        (lambda c: c.update(encoder={"config": {}}),
         r"'encoder' is \{'config': \{\}\}, not an encoder identity"),
        (lambda c: c.update(encoder={"name": "demo", "weights_sha256": 3}),
         r"not an encoder identity"),
        (lambda c: c["cameras"].append(dict(c["cameras"][0])),
         r"camera 'observation.images.scene' is listed twice"),
    ],
    ids=["float_grid", "encoder_without_name", "encoder_digest_int", "camera_twice"],
)  # fmt: skip
def test_a_config_naming_what_no_adapter_has_is_refused_at_load(
    tmp_path: Path, edit: Callable[[dict[str, Any]], None], message: str
) -> None:
    folder = _edited(tmp_path, edit)
    with pytest.raises(FrtcUserError, match=message) as err:
        FutureRTCAdapter.from_pretrained(folder)
    assert CONFIG_FILE in str(err.value) and "\n" not in str(err.value)


def test_weights_of_a_diverged_run_are_refused(tmp_path: Path) -> None:
    folder = identity_adapter().save_pretrained(tmp_path / "adapter")
    weights = load_file(str(folder / WEIGHTS_FILE))
    name = sorted(k for k in weights if weights[k].is_floating_point())[0]
    weights[name] = torch.full_like(weights[name], float("nan"))
    save_file(weights, str(folder / WEIGHTS_FILE))
    with pytest.raises(FrtcUserError, match=rf"non-finite values .* \['{name}'\].* diverged"):
        FutureRTCAdapter.from_pretrained(folder)


def test_saving_onto_a_file_is_refused(tmp_path: Path) -> None:
    target = tmp_path / "model"
    target.write_text("not a folder")
    with pytest.raises(FrtcUserError, match="is a file, not a folder"):
        identity_adapter().save_pretrained(target)
    assert target.read_text() == "not a folder"


def test_saving_into_an_existing_export_replaces_it(tmp_path: Path) -> None:
    folder = identity_adapter(d_max=3).save_pretrained(tmp_path / "model")
    (folder / "README.md").write_text("notes")
    identity_adapter(d_max=5).save_pretrained(folder)
    assert FutureRTCAdapter.from_pretrained(folder).config.d_max == 5
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted([CONFIG_FILE, WEIGHTS_FILE, "README.md"])


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float64])
def test_an_adapter_cast_to_another_precision_names_the_fix(dtype: torch.dtype) -> None:
    adapter = identity_adapter().to(dtype)
    z = {c: torch.randn(1, T, DIM) for c in CAMERAS}
    args = (torch.zeros(1, 4), torch.zeros(1, 2, 4), torch.ones(1, 2, dtype=torch.bool))
    with pytest.raises(FrtcUserError, match=rf"weights are {dtype}; .* adapter.float\(\)"):
        adapter(z, z, *args, torch.tensor([2]))
    out = adapter.float()(z, z, *args, torch.tensor([2]))
    assert out.s_hat.dtype == torch.float32


def test_a_lerobot_policy_folder_passed_by_mistake_is_named(tmp_path: Path) -> None:
    policy = tmp_path / "pretrained_model"
    policy.mkdir()
    (policy / "config.json").write_text(json.dumps({"type": "smolvla"}))
    (policy / "model.safetensors").write_bytes(b"")
    with pytest.raises(FrtcUserError, match=r"is not an adapter folder .* frtc-train exported"):
        FutureRTCAdapter.from_pretrained(policy)
    shutil.copy(policy / "config.json", policy / CONFIG_FILE)
    shutil.copy(policy / "model.safetensors", policy / WEIGHTS_FILE)
    with pytest.raises(FrtcUserError, match=r"is not an frtc-adapter config"):
        FutureRTCAdapter.from_pretrained(policy)
