"""``frtc-train validate`` with an adapter that does not fit the policy or the scene: refused in
one line before any episode runs.

Before: an adapter predicting only some of the policy's cameras ran ``futurertc`` with the
stale latent of every other camera, reported as the full adapter; one trained on latents of
another grid or width failed only at its first chunk, after every mode before it had run all
its episodes; one trained on relative actions ran in the absolute ``push`` scene when the
policy records no training scene (a VLA) and no ``--scene`` was given.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from frtc_train.adapter import AdapterConfig, CameraLayout, FutureRTCAdapter
from frtc_train.cli.main import main
from tests.fixtures.validation_factory import CAMERAS, DIM, GRID, write_models

FAST = ["--episodes", "1", "--max-seconds", "0.3", "--execute", "4", "--delays", "2", "--quiet"]


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The toy demo policy (cameras scene and wrist, 4 x 4 latents of width 16)."""
    return write_models(tmp_path_factory.mktemp("models"))[0]


def _adapter(
    folder: Path,
    cameras: list[str],
    grid: list[int] = GRID,
    dim: int = DIM,
    actions: str = "absolute",
) -> Path:
    config = AdapterConfig(
        cameras=[CameraLayout(key=c, grid=grid, dim=dim) for c in cameras], state_dim=4,
        action_dim=4, d_max=8, rollforward={"mode": actions}, hidden=16, motion_dim=16,
        motion_layers=1, motion_heads=2, synth_dim=8, fuse_blocks=1, scm_hidden=16, scm_layers=2,
    )  # fmt: skip
    return FutureRTCAdapter(config).save_pretrained(folder / "model")


def _refused(argv: list[str], out: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["validate", *argv, *FAST, "--output", str(out)]) == 2
    assert not out.exists()
    return capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize("mode", ["futurertc", "futurertc_rtc", "futurertc/true_state"])
def test_an_adapter_for_fewer_cameras_is_refused_for_its_predicting_modes(
    policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    adapter = _adapter(tmp_path / "one", CAMERAS[:1])
    argv = [str(adapter), "--policy", str(policy), "--modes", "sync", mode]
    error = _refused(argv, tmp_path / "out", capsys)
    runtime = mode.split("/")[0]  # a gap mode runs futurertc's runtime
    assert f"mode {runtime}: the policy reads camera '{CAMERAS[1]}'" in error, error
    assert f"the adapter does not predict (it predicts {CAMERAS[0]})" in error, error


def test_scm_and_vlash_run_with_an_adapter_for_fewer_cameras(policy: Path, tmp_path: Path) -> None:
    """They feed the policy the stale latents by design (only the state is corrected)."""
    adapter = _adapter(tmp_path / "one", CAMERAS[:1])
    out = tmp_path / "out"
    argv = [str(adapter), "--policy", str(policy), "--modes", "scm", "vlash"]
    assert main(["validate", *argv, *FAST, "--output", str(out)]) == 0
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["scm", "vlash"]


@pytest.mark.parametrize(("grid", "dim", "shape"), [([2, 2], DIM, "[4, 16]"), (GRID, 8, "[16, 8]")])
def test_an_adapter_of_another_latent_layout_is_refused_before_any_episode(
    policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    grid: list[int], dim: int, shape: str,
) -> None:  # fmt: skip
    adapter = _adapter(tmp_path / "other", CAMERAS, grid, dim)
    argv = [str(adapter), "--policy", str(policy), "--modes", "sync", "scm"]
    error = _refused(argv, tmp_path / "out", capsys)
    assert f"mode scm: the adapter was trained on latents of camera '{CAMERAS[0]}'" in error
    assert f"of shape {shape}" in error and "the policy's encoder gives [16, 16]" in error, error


def test_a_compared_adapter_that_does_not_fit_names_its_option(
    policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    adapter, other = _adapter(tmp_path / "main", CAMERAS), _adapter(tmp_path / "one", CAMERAS[:1])
    argv = [str(adapter), "--policy", str(policy), "--modes", "futurertc"]
    error = _refused([*argv, "--compare", f"one={other}"], tmp_path / "out", capsys)
    assert error.startswith(f"frtc-train: error: --compare one={other}: mode futurertc:")


def test_an_adapter_of_relative_actions_needs_a_relative_scene(
    policy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The toy policy records no training scene, as a SmolVLA or pi0.5 checkpoint does."""
    adapter = _adapter(tmp_path / "delta", CAMERAS, actions="delta")
    argv = [str(adapter), "--policy", str(policy), "--modes", "stale", "futurertc"]
    error = _refused(argv, tmp_path / "out", capsys)
    assert "the adapter rolls the state forward with delta actions but the push scene" in error
    assert "pass --scene push-relative or push-slide" in error, error
    out = tmp_path / "slide"
    assert main(["validate", *argv, "--scene", "push-slide", *FAST, "--output", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["settings"]["scene"] == "push-slide"
    argv = [str(_adapter(tmp_path / "abs", CAMERAS)), "--policy", str(policy), "--modes", "stale"]
    assert main(["validate", *argv, "--compare", f"delta={adapter}", *FAST]) == 2
    assert f"--compare delta={adapter}: the adapter rolls" in capsys.readouterr().err
