"""FutureRTCAdapter: identity at init, warp, any cameras/grids, budgets, save/load, learning."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError
from frtc_data.sampler import DelaySampler
from frtc_train.adapter import AdapterConfig, FutureRTCAdapter, adapter_summary, count_parameters
from frtc_train.adapter.losses import LossWeights, adapter_loss, obs_loss
from frtc_train.adapter.motion import physical_features
from frtc_train.adapter.summary import example_inputs
from frtc_train.adapter.task import state_tuples
from frtc_train.adapter.warp import warp
from tests.fixtures.latent_cache_factory import write_latent_cache

CAMS = {"front": ((2, 3), 8, "float16"), "wrist": ((4, 4), 8, "bfloat16")}
SMALL = {"hidden": 16, "motion_dim": 16, "motion_heads": 2, "synth_dim": 8, "scm_hidden": 16}


@pytest.fixture
def cache(tmp_path: Path) -> LatentCache:
    root = write_latent_cache(tmp_path / "c", [12, 9], cameras=CAMS, state_dim=4, action_dim=3,
                              values="random")  # fmt: skip
    return LatentCache(root)


def _for_cache(cache: LatentCache, d_max: int, **options: Any) -> FutureRTCAdapter:
    """A fresh adapter with statistics on the cache's delay tuples (every episode)."""
    tuples = state_tuples(cache, d_max, None)
    return FutureRTCAdapter.for_cache(cache, d_max=d_max, tuples=tuples, **options)


def _adapter(cache: LatentCache, **options: object) -> FutureRTCAdapter:
    rf = {"mode": "delta", "state_dims": [0, 1, 2], "action_dims": [0, 1, 2]}
    return _for_cache(cache, 4, rollforward=rf, **{**SMALL, **options})


def test_untrained_adapter_is_the_identity(cache: LatentCache) -> None:
    adapter = _adapter(cache)
    batch = DelaySampler(cache, d_max=4, chunk_size=2).batch(6)
    out = adapter.predict(batch)
    for key in CAMS:
        assert torch.equal(out.z_hat[key], batch["z_stale"][key])
    s_tilde = adapter.rollforward.roll(
        batch["s_stale"], batch["actions_committed"], batch["committed_mask"]
    )
    assert torch.equal(out.s_tilde, s_tilde)
    assert torch.allclose(out.s_hat, s_tilde)
    assert out.alpha["wrist"].shape == (6, 16) and out.beta["front"].shape == (6, 6)
    assert out.flow["front"].shape == (6, 6, 2)


def test_gradients_reach_every_module(cache: LatentCache) -> None:
    adapter = _adapter(cache)
    batch = DelaySampler(cache, d_max=4, chunk_size=2, seed=1).batch(4)
    terms = adapter_loss(adapter, adapter.predict(batch), batch, LossWeights(policy=0.0))
    terms["loss"].backward()
    # zero-initialised heads get gradients at once; their inputs get them after one update
    assert adapter.opm is not None and adapter.scm is not None
    assert adapter.opm.synth_head.weight.grad.abs().sum() > 0
    assert adapter.opm.flow_head[-1].weight.grad.abs().sum() > 0
    assert adapter.scm.head.weight.grad.abs().sum() > 0


def test_warp_moves_content_and_is_exact_at_zero_flow() -> None:
    z = torch.arange(12.0).reshape(1, 12, 1)  # 3 x 4 grid, value = token number
    assert torch.equal(warp(z, torch.zeros(1, 12, 2), (3, 4)), z)
    right = torch.zeros(1, 12, 2)
    right[..., 0] = 1.0  # content moves one token to the right (border clamped)
    got = warp(z, right, (3, 4)).reshape(3, 4)
    assert got.tolist() == [[0, 0, 1, 2], [4, 4, 5, 6], [8, 8, 9, 10]]
    half = torch.zeros(1, 12, 2)
    half[..., 1] = 0.5  # half a row down: average of this row and the one above
    assert warp(z, half, (3, 4)).reshape(3, 4)[2, 0].item() == pytest.approx(6.0)


def test_physical_features() -> None:
    a = torch.tensor([[[1.0], [3.0], [-2.0], [9.0]]])
    mask = torch.tensor([[True, True, True, False]])
    u = physical_features(a, mask)[0]
    assert u[:, 0].tolist() == [1.0, 3.0, -2.0, 0.0]  # a_i
    assert u[:, 1].tolist() == [1.0, 4.0, 2.0, 0.0]  # cumulative sum
    assert u[:, 2].tolist() == [0.0, 2.0, -5.0, 0.0]  # increment
    assert u[:, 3].tolist() == [1.0, 4.0, 6.0, 0.0]  # path length
    assert u[:, 4].tolist() == pytest.approx([1 / 3, 2 / 3, 1.0, 0.0])  # i / d


@pytest.mark.parametrize(
    ("name", "grid", "dim", "budget"),
    [("smolvla", (8, 8), 960, 6e6), ("pi05", (16, 16), 2048, 7e6)],
)
def test_parameter_budget_at_paper_shapes(name: str, grid: tuple, dim: int, budget: float) -> None:
    cams = [{"key": f"cam{i}", "grid": list(grid), "dim": dim} for i in range(3)]
    config = AdapterConfig(cameras=cams, state_dim=14, action_dim=14, d_max=20)
    params = count_parameters(FutureRTCAdapter(config))
    assert 1e6 < params <= budget, f"{name}: {params} parameters"


def test_summary_reports_params_and_latency() -> None:
    cams = [{"key": "a", "grid": [2, 2], "dim": 8}]
    config = AdapterConfig(cameras=cams, state_dim=3, action_dim=3, d_max=3, **SMALL)
    summary = adapter_summary(config, repeats=2)
    assert summary["params"] == count_parameters(FutureRTCAdapter(config))
    assert summary["params_scm"] > 0 and summary["latency_ms"] > 0


def test_save_and_load_round_trip(cache: LatentCache, tmp_path: Path) -> None:
    adapter = _adapter(cache)
    with torch.no_grad():
        for p in adapter.parameters():
            p.add_(0.01 * torch.randn_like(p))
    folder = adapter.save_pretrained(tmp_path / "export")
    assert sorted(p.name for p in folder.iterdir()) == [
        "adapter.safetensors",
        "adapter_config.json",
    ]
    again = FutureRTCAdapter.from_pretrained(folder)
    batch = example_inputs(adapter.config, batch=3, delay=2)
    a, b = adapter.predict(batch), again.predict(batch)
    for key in CAMS:
        assert torch.equal(a.z_hat[key], b.z_hat[key])
        assert not torch.equal(a.z_hat[key], batch["z_stale"][key])  # weights really changed
    assert torch.equal(a.s_hat, b.s_hat)
    assert torch.equal(again.norm.latent_std, adapter.norm.latent_std)


def test_load_errors_are_user_errors(cache: LatentCache, tmp_path: Path) -> None:
    with pytest.raises(FrtcUserError, match="is not an adapter folder"):
        FutureRTCAdapter.from_pretrained(tmp_path)
    folder = _adapter(cache).save_pretrained(tmp_path / "x")
    meta = json.loads((folder / "adapter_config.json").read_text())
    meta["config"]["hidden"] = 24
    (folder / "adapter_config.json").write_text(json.dumps(meta))
    with pytest.raises(FrtcUserError, match="does not match its config"):
        FutureRTCAdapter.from_pretrained(folder)
    meta["config"]["hiden"] = meta["config"].pop("hidden")
    (folder / "adapter_config.json").write_text(json.dumps(meta))
    with pytest.raises(FrtcUserError, match="did you mean 'hidden'"):
        FutureRTCAdapter.from_pretrained(folder)


def test_ablation_switches(cache: LatentCache) -> None:
    batch = DelaySampler(cache, d_max=4, chunk_size=2).batch(3)
    stale = _adapter(cache, scm=False, opm=False)
    assert count_parameters(stale) == 0
    out = stale.predict(batch)
    assert out.z_hat["front"] is batch["z_stale"]["front"]
    scm_only = _adapter(cache, opm=False)
    assert scm_only.opm is None and scm_only.scm is not None


def test_config_checks() -> None:
    cams = [{"key": "a", "grid": [2, 2], "dim": 8}, {"key": "b", "grid": [2, 2], "dim": 4}]
    with pytest.raises(FrtcUserError, match="different latent widths"):
        AdapterConfig(cameras=cams, state_dim=3, action_dim=3, d_max=3)
    with pytest.raises(FrtcUserError, match="unknown rollforward mode"):
        AdapterConfig(cameras=cams[:1], state_dim=3, action_dim=3, d_max=3,
                      rollforward={"mode": "absolut"})  # fmt: skip


def _moving_blob_cache(root: Path) -> LatentCache:
    """A 1 x 8 grid whose bright token sits at x = state; actions move it by 0 or 1 token."""
    rng = np.random.default_rng(0)
    lengths = [16] * 12
    cams = {"cam": ((1, 8), 4, "float16")}
    write_latent_cache(root, lengths, cameras=cams, state_dim=1, action_dim=1, values="random")
    steps = rng.integers(0, 2, size=sum(lengths)).astype(np.float32)
    x = np.zeros(sum(lengths), np.float32)
    for e in range(len(lengths)):
        lo = e * 16
        x[lo : lo + 16] = np.concatenate([[0.0], np.cumsum(steps[lo : lo + 15])]) % 8
    z = np.full((sum(lengths), 8, 4), 0.1, np.float32)
    z[np.arange(sum(lengths)), x.astype(int)] = [2.0, -1.0, 1.0, 0.5]
    np.save(root / "latents" / "cam.npy", z.astype(np.float16))
    np.save(root / "state.npy", x[:, None])
    np.save(root / "action.npy", steps[:, None])
    (root / "stats.json").unlink()  # statistics then come from the arrays themselves
    return LatentCache(root)


@pytest.fixture
def one_thread() -> Iterator[None]:
    """Tiny training loops run far faster single-threaded on a shared 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.integration
def test_adapter_learns_to_transport_latents(tmp_path: Path, one_thread: None) -> None:
    torch.manual_seed(0)
    cache = _moving_blob_cache(tmp_path / "blob")
    adapter = _for_cache(
        cache, 3, rollforward={"mode": "delta"}, hidden=32, motion_dim=32,
        motion_heads=2, synth_dim=16, scm=False, fuse_blocks=1,
    )  # fmt: skip
    sampler = DelaySampler(cache, d_max=3, chunk_size=1, seed=0)
    held = sampler.draw(256, step=10**6)
    with torch.no_grad():
        stale = obs_loss(adapter, adapter.predict(held), held).item()
    opt = torch.optim.Adam(adapter.parameters(), lr=3e-3)
    weights = LossWeights(policy=0.0, state=0.0)
    for _ in range(80):
        batch = sampler.batch(32)
        loss = adapter_loss(adapter, adapter.predict(batch), batch, weights)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        trained = obs_loss(adapter, adapter.predict(held), held).item()
    print(f"held-out L_obs: stale {stale:.4f}, trained {trained:.4f}")
    assert trained < 0.5 * stale, (trained, stale)


GOLDEN = Path(__file__).parent / "golden" / "adapter"


def _golden_adapter() -> FutureRTCAdapter:
    """The small adapter whose export and outputs are committed under tests/golden/adapter."""
    cams = [{"key": "front", "grid": [2, 3], "dim": 8}, {"key": "wrist", "grid": [3, 3], "dim": 8}]
    rf = {"mode": "delta_pose", "rotation": "axis_angle", "frame": "world",
          "position_state": [0, 1, 2], "position_action": [0, 1, 2],
          "rotation_state": [3, 4, 5], "rotation_action": [3, 4, 5],
          "gripper_state": [6], "gripper_action": [6]}  # fmt: skip
    config = AdapterConfig(cameras=cams, state_dim=7, action_dim=7, d_max=4, rollforward=rf,
                           **SMALL)  # fmt: skip
    torch.manual_seed(0)
    adapter = FutureRTCAdapter(config)
    with torch.no_grad():
        for p in adapter.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return adapter


def test_golden_adapter_output() -> None:
    """A committed export must load and reproduce its committed outputs.

    Regenerate (after an intended change of the architecture or format) with
    ``FRTC_REGENERATE_GOLDEN=1 pytest tests/frtc_train/adapter/test_adapter.py -k golden``.
    """
    from safetensors.torch import load_file, save_file

    if os.environ.get("FRTC_REGENERATE_GOLDEN") == "1":
        adapter = _golden_adapter()
        adapter.save_pretrained(GOLDEN)
        inputs = example_inputs(adapter.config, batch=3, delay=3)
        inputs["actions_committed"] = 0.2 * inputs["actions_committed"]
        out = adapter.predict(inputs)
        flat = {f"in.{k}": v for k, v in inputs.items() if not isinstance(v, dict)}
        flat.update({f"in.z_stale.{k}": v for k, v in inputs["z_stale"].items()})
        flat.update({f"in.z_init.{k}": v for k, v in inputs["z_init"].items()})
        flat.update({f"out.z_hat.{k}": v for k, v in out.z_hat.items()})
        flat["out.s_hat"] = out.s_hat
        save_file({k: v.contiguous() for k, v in flat.items()}, str(GOLDEN / "io.safetensors"))
    adapter = FutureRTCAdapter.from_pretrained(GOLDEN)
    io = load_file(str(GOLDEN / "io.safetensors"))
    keys = adapter.config.camera_keys
    out = adapter(
        {k: io[f"in.z_stale.{k}"] for k in keys}, {k: io[f"in.z_init.{k}"] for k in keys},
        io["in.s_stale"], io["in.actions_committed"], io["in.committed_mask"], io["in.delay"],
    )  # fmt: skip
    for k in keys:
        torch.testing.assert_close(out.z_hat[k], io[f"out.z_hat.{k}"], rtol=1e-5, atol=1e-5)
        assert (io[f"out.z_hat.{k}"] - io[f"in.z_stale.{k}"]).abs().max() > 1e-2  # not identity
    torch.testing.assert_close(out.s_hat, io["out.s_hat"], rtol=1e-5, atol=1e-5)


def test_native_latents_and_autocast(cache: LatentCache) -> None:
    """Half-precision batches and bf16 autocast still give float32 roll-forward and output."""
    adapter = _adapter(cache)
    batch = DelaySampler(cache, d_max=4, chunk_size=2, latent_output="native").batch(4)
    assert batch["z_stale"]["wrist"].dtype == torch.bfloat16
    out = adapter.predict(batch)
    assert out.z_hat["wrist"].dtype == torch.float32
    assert torch.equal(out.z_hat["wrist"], batch["z_stale"]["wrist"].float())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        cast = adapter.predict(batch)
    assert cast.s_tilde.dtype == torch.float32
    assert torch.equal(cast.s_tilde, out.s_tilde)


def _absolute_adapter(cache: LatentCache, **options: object) -> FutureRTCAdapter:
    rf = {"mode": "absolute", "state_dims": [0, 1, 2], "action_dims": [0, 1, 2]}
    return _for_cache(cache, 4, rollforward=rf, **{**SMALL, **options})


def test_scm_context_lets_the_correction_see_the_stale_state_and_command_speed(
    cache: LatentCache, tmp_path: Path
) -> None:
    """Absolute targets: s~ ignores s[g] on the mapped dims. The paper's SCM cannot tell two
    stale states apart; with ``scm_context`` it can, and it sees the last command increment."""
    batch = DelaySampler(cache, d_max=4, chunk_size=2, seed=3).batch(8)
    moved = dict(batch, s_stale=batch["s_stale"] + 0.5 * torch.tensor([1.0, 1.0, 1.0, 0.0]))
    for context in (False, True):
        adapter = _absolute_adapter(cache, scm_context=context)
        assert adapter.scm is not None
        with torch.no_grad():
            for p in adapter.scm.parameters():
                p.add_(0.1 * torch.randn_like(p))
        a, b = adapter.predict(batch), adapter.predict(moved)
        assert torch.equal(a.s_tilde[:, :3], b.s_tilde[:, :3])  # the roll-forward ignores s[g]
        differs = not torch.allclose(a.s_hat[:, :3], b.s_hat[:, :3])
        assert differs is context
    again = FutureRTCAdapter.from_pretrained(adapter.save_pretrained(tmp_path / "ctx"))
    assert again.config.scm_context and torch.equal(again.predict(batch).s_hat, a.s_hat)
    faster = batch["actions_committed"].clone()
    faster[:, 1] += 0.3  # a different last increment (rows with d >= 2) changes the correction
    changed = adapter.predict(dict(batch, actions_committed=faster))
    rows = (batch["delay"] == 2) | (batch["delay"] == 3)  # a[1] is a[h-1] or a[h-2] there
    assert rows.any()  # the seeded batch has such rows
    assert not torch.allclose(changed.s_hat[rows] - changed.s_tilde[rows],
                              a.s_hat[rows] - a.s_tilde[rows])  # fmt: skip
