"""FutureRTCAdapter as a robot team meets it: folders, devices, ill-fitting inputs, d = 0."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import FutureRTCAdapter
from tests.fixtures.validation_factory import CAMERAS, DIM, GRID, identity_adapter

T = GRID[0] * GRID[1]


def _perturbed() -> FutureRTCAdapter:
    adapter = identity_adapter(d_max=4)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in adapter.parameters():  # leave the identity: every head non-zero
            p.add_(0.05 * torch.randn(p.shape, generator=generator))
    return adapter.eval()


def _inputs(b: int = 2, d: list[int] | None = None):
    generator = torch.Generator().manual_seed(1)
    z = {c: torch.randn(b, T, DIM, generator=generator) for c in CAMERAS}
    s = torch.randn(b, 4, generator=generator)
    a = torch.randn(b, 4, 4, generator=generator)
    delays = torch.tensor(d or [0, 3])
    mask = torch.arange(4)[None] < delays[:, None]
    return z, s, a, mask, delays


def test_a_row_with_nothing_committed_is_already_at_execution_time() -> None:
    """d = 0: the prediction is the observation itself, also for a trained adapter."""
    z, s, a, mask, delays = _inputs()
    with torch.no_grad():
        out = _perturbed()(z, z, s, a, mask, delays)
    torch.testing.assert_close(out.s_hat[0], s[0])
    torch.testing.assert_close(out.s_tilde[0], s[0])
    assert not out.s_delta[0].any()
    for c in CAMERAS:
        torch.testing.assert_close(out.z_hat[c][0], z[c][0])
        assert (out.z_hat[c][1] - z[c][1]).abs().max() > 1e-3  # d = 3 still predicts
    assert (out.s_hat[1] - s[1]).abs().max() > 1e-3


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda z, s, a, m: (z, s[:, :3], a, m), r"s_stale has shape \[2, 3\] .* 4-value states"),
        (lambda z, s, a, m: (z, s, a[..., :3], m), r"actions have shape \[2, 4, 3\] .*\[2, d, 4"),
        (lambda z, s, a, m: (z, s, a, m[:, :2]), r"mask has shape \[2, 2\]"),
        (lambda z, s, a, m: ({CAMERAS[0]: z[CAMERAS[0]]}, s, a, m),
         rf"z_stale has no latents of camera '{CAMERAS[1]}'"),
        (lambda z, s, a, m: ({k: v[:, :8] for k, v in z.items()}, s, a, m),
         r"has shape \[2, 8, 16\] but the adapter was trained on \[2, 16, 16\] latents \(a 4x4"),
    ],
)  # fmt: skip
def test_inputs_laid_out_for_another_policy_are_named(change, message) -> None:
    z, s, a, mask, delays = _inputs()
    z, s, a, mask = change(z, s, a, mask)
    with pytest.raises(FrtcUserError, match=message):
        identity_adapter(d_max=4)(z, _inputs()[0], s, a, mask, delays)


def test_a_delay_above_d_max_names_it() -> None:
    z, s, _, _, _ = _inputs()
    a, mask = torch.zeros(2, 6, 4), torch.ones(2, 6, dtype=torch.bool)
    with pytest.raises(
        FrtcUserError, match=r"a delay of 6 committed actions is above .*d_max \(4\)"
    ):
        identity_adapter(d_max=4)(z, z, s, a, mask, torch.full((2,), 6))


def test_a_moved_folder_loads_the_same_adapter(tmp_path: Path) -> None:
    adapter = _perturbed()
    folder = adapter.save_pretrained(tmp_path / "a" / "model")
    moved = Path(shutil.move(str(folder), tmp_path / "elsewhere"))
    again = FutureRTCAdapter.from_pretrained(moved).eval()
    z, s, a, mask, delays = _inputs(d=[2, 4])
    with torch.no_grad():
        torch.testing.assert_close(again(z, z, s, a, mask, delays).s_hat,
                                   adapter(z, z, s, a, mask, delays).s_hat)  # fmt: skip
    shutil.copytree(moved, tmp_path / "run" / "model")
    with pytest.raises(
        FrtcUserError, match=r"run is not an .*a training run keeps it in .*run/model"
    ):
        FutureRTCAdapter.from_pretrained(tmp_path / "run")
    weights = moved / "adapter.safetensors"
    weights.write_bytes(weights.read_bytes()[:-9])
    with pytest.raises(
        FrtcUserError, match=r"adapter.safetensors cannot be read .*export it again"
    ):
        FutureRTCAdapter.from_pretrained(moved)


def _edit(folder: Path, edit) -> None:
    path = folder / "adapter_config.json"
    meta = json.loads(path.read_text())
    path.write_text(json.dumps(edit(meta)))


def _drop(data: dict, key: str) -> dict:
    return {k: v for k, v in data.items() if k != key}


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: {**m, "version": 2}, r"version 2, written by a newer frtc .*upgrade frtc"),
        (lambda m: {**m, "version": 0}, r"version 0, not 1; export the adapter again"),
        (lambda m: [m], r"is not an frtc-adapter config"),
        (lambda m: _drop(m, "config"), r"has no 'config' map"),
        (lambda m: {**m, "config": _drop(m["config"], "state_dim")},
         r"the required key 'state_dim' is missing"),
        (lambda m: {**m, "config": {**m["config"], "d_max": "8"}}, r"'d_max' is '8' \(str\)"),
        (lambda m: {**m, "config": {**m["config"], "scm": 1}}, r"'scm' is 1 \(int\), not bool"),
        (lambda m: {**m, "config": {**m["config"], "hidden": True}}, r"'hidden' is True \(bool\)"),
        (lambda m: {**m, "config": {**m["config"], "cameras": [{"key": "x", "grid": [1, 1],
                                                               "dim": 16, "fps": 30}]}},
         r"cameras\[0\]: unknown key 'fps'"),
    ],
)  # fmt: skip
def test_a_config_this_frtc_cannot_read_is_one_line(tmp_path: Path, edit, message) -> None:
    folder = identity_adapter().save_pretrained(tmp_path / "model")
    _edit(folder, edit)
    with pytest.raises(FrtcUserError, match=message) as err:
        FutureRTCAdapter.from_pretrained(folder)
    assert "\n" not in str(err.value) and "adapter_config.json" in str(err.value)


def test_a_device_this_machine_lacks_is_refused(tmp_path: Path) -> None:
    folder = identity_adapter().save_pretrained(tmp_path / "model")
    with pytest.raises(FrtcUserError, match=r"device 'tpu' is not a torch device"):
        FutureRTCAdapter.from_pretrained(folder, map_location="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(FrtcUserError, match=r"CUDA is not available here: use cpu"):
            FutureRTCAdapter.from_pretrained(folder, map_location="cuda")
    else:
        many = torch.cuda.device_count()
        with pytest.raises(FrtcUserError, match=rf"this machine has {many} CUDA device"):
            FutureRTCAdapter.from_pretrained(folder, map_location=f"cuda:{many}")
    loaded = FutureRTCAdapter.from_pretrained(folder, map_location=torch.device("cpu"))
    assert next(loaded.parameters()).device.type == "cpu"


def test_a_policy_on_a_device_this_machine_lacks_is_refused(tmp_path: Path) -> None:
    """build_policy checks device= before loading (torch's raw error came from deep inside)."""
    from frtc_train.policies.base import build_policy
    from tests.fixtures.validation_factory import write_models

    policy_dir, _ = write_models(tmp_path / "models")
    with pytest.raises(FrtcUserError, match=r"device 'tpu' is not a torch device"):
        build_policy("demo", policy_dir, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(FrtcUserError, match=r"CUDA is not available here: use cpu"):
            build_policy("demo", policy_dir, device="cuda")
    assert build_policy("demo", policy_dir, device="cpu").device.type == "cpu"


def test_training_records_the_policys_chunk(tmp_path: Path) -> None:
    """An adapter trained with a frozen policy keeps its chunk size H (the runtime checks it)."""
    from frtc_train.cli.main import main
    from frtc_train.policies.demo_policy.model import DemoPolicy
    from tests.fixtures.latent_cache_factory import write_latent_cache
    from tests.fixtures.validation_factory import tiny_policy_net, write_models

    policy_dir, _ = write_models(tmp_path / "models", chunk_size=6)
    identity = DemoPolicy(tiny_policy_net(6)).encoder_identity()
    layout = {c: (tuple(GRID), DIM, "float16") for c in CAMERAS}
    cache = write_latent_cache(tmp_path / "cache", [12, 10], cameras=layout, state_dim=4,
                               action_dim=4, values="random", encoder=identity)  # fmt: skip
    debug = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"
    out = tmp_path / "run"
    argv = [str(debug), f"data.cache={cache}", f"output_dir={out}", "train.steps=1"]
    argv += ["policy.backend=demo", f"policy.checkpoint={policy_dir}", "data.chunk_size=6"]
    assert main(argv) == 0
    assert FutureRTCAdapter.load_config(out / "model").chunk_size == 6
