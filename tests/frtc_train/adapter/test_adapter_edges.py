"""FutureRTCAdapter at shapes and settings nobody trained on: widths, dtypes, odd grids."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.adapter import AdapterConfig, FutureRTCAdapter
from frtc_train.adapter.config import AdapterSettings
from frtc_train.adapter.summary import example_inputs

SMALL = {"hidden": 16, "motion_dim": 16, "motion_heads": 2, "synth_dim": 8, "scm_hidden": 16}


def _perturbed(cameras: list[dict], state_dim: int = 4, action_dim: int = 4, d_max: int = 5,
               **options: object) -> FutureRTCAdapter:  # fmt: skip
    """An adapter away from the identity (every head non-zero), in eval mode."""
    config = AdapterConfig(
        cameras=cameras, state_dim=state_dim, action_dim=action_dim, d_max=d_max,
        rollforward={"mode": "delta"}, **{**SMALL, **options},
    )  # fmt: skip
    adapter = FutureRTCAdapter(config)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in adapter.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=generator))
    return adapter.eval()


@pytest.mark.parametrize(
    ("name", "value", "low"),
    [("motion_heads", 0, 1), ("hidden", 1, 2), ("motion_layers", 0, 1), ("scm_layers", 0, 1),
     ("scm_hidden", -1, 1), ("fuse_blocks", -1, 0), ("synth_dim", 0, 1)],
)  # fmt: skip
def test_a_width_no_module_can_be_built_with_is_named(name: str, value: int, low: int) -> None:
    """A recipe's adapter section is refused when it is read, not with a traceback later."""
    message = rf"adapter config: {name} must be a whole number >= {low}, got {value}"
    with pytest.raises(FrtcUserError, match=message):
        AdapterSettings(**{name: value})  # type: ignore[arg-type]
    cameras = [{"key": "front", "grid": [2, 2], "dim": 8}]
    with pytest.raises(FrtcUserError, match=message):
        _perturbed(cameras, **{name: value})


def test_float64_actions_give_the_float32_prediction() -> None:
    """Actions straight from numpy (float64) are read as float32, not a dtype crash."""
    adapter = _perturbed([{"key": "front", "grid": [3, 4], "dim": 8}], scm_context=True)
    batch = example_inputs(adapter.config, batch=3, delay=3)
    with torch.no_grad():
        want = adapter.predict(batch)
        got = adapter.predict({**batch, "actions_committed": batch["actions_committed"].double()})
    assert torch.equal(got.z_hat["front"], want.z_hat["front"])
    assert torch.equal(got.s_hat, want.s_hat)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"committed_mask": lambda m, d: m.long()}, r"mask is torch.int64, not torch.bool"),
        ({"committed_mask": lambda m, d: m.float()}, r"mask is torch.float32, not torch.bool"),
        ({"delay": lambda m, d: d[:, None]}, r"delay has shape \[3, 1\], not \[3\]"),
        ({"delay": lambda m, d: d[0]}, r"delay has shape \[\], not \[3\]"),
    ],
)
def test_a_mask_or_delay_of_another_layout_is_named(change: dict, message: str) -> None:
    adapter = _perturbed([{"key": "front", "grid": [2, 2], "dim": 8}])
    batch = example_inputs(adapter.config, batch=3, delay=2)
    ((key, edit),) = change.items()
    batch[key] = edit(batch["committed_mask"], batch["delay"])
    with pytest.raises(FrtcUserError, match=message):
        adapter.predict(batch)


@pytest.mark.parametrize(
    "grids",
    [[(16, 12)], [(1, 1)], [(1, 197)], [(3, 5), (1, 1), (3, 5), (8, 8)]],
)
def test_odd_grids_predict_train_and_reload_bit_identically(
    grids: list[tuple[int, int]], tmp_path: Path
) -> None:
    """Non-square grids, one token, a CLS-style token row, four cameras of mixed grids."""
    cameras = [{"key": f"cam{i}", "grid": list(g), "dim": 8} for i, g in enumerate(grids)]
    adapter = _perturbed(cameras, state_dim=3, action_dim=2, d_max=4)
    batch = example_inputs(adapter.config, batch=2)
    batch["z_stale"] = {k: v.to(torch.bfloat16) for k, v in batch["z_stale"].items()}
    out = adapter.predict(batch)
    loss = sum(v.square().mean() for v in out.z_hat.values()) + out.s_hat.square().mean()
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in adapter.parameters() if p.grad is not None)
    for cam, (gh, gw) in zip(cameras, grids, strict=True):
        assert out.z_hat[cam["key"]].shape == (2, gh * gw, 8)
        assert out.flow[cam["key"]].shape == (2, gh * gw, 2)
        assert out.alpha[cam["key"]].shape == (2, gh * gw)
    reloaded = FutureRTCAdapter.from_pretrained(adapter.save_pretrained(tmp_path / "a")).eval()
    with torch.no_grad():
        before, after = adapter.predict(batch), reloaded.predict(batch)
    for key in before.z_hat:
        assert torch.equal(before.z_hat[key], after.z_hat[key])
    assert torch.equal(before.s_hat, after.s_hat)


def test_a_loaded_adapter_is_in_eval_mode_and_predicts_as_the_saved_one(tmp_path: Path) -> None:
    """``from_pretrained`` returns eval mode, as transformers' does: in training mode the
    transformer skips its eval fast path and a caller's prediction differed by ~3e-6."""
    cameras = [{"key": "cam0", "grid": [4, 4], "dim": 8}]
    adapter = _perturbed(cameras, state_dim=3, action_dim=2, d_max=4).eval()
    loaded = FutureRTCAdapter.from_pretrained(adapter.save_pretrained(tmp_path / "a"))
    assert not loaded.training and not any(m.training for m in loaded.modules())
    batch = example_inputs(adapter.config, batch=2)
    with torch.no_grad():
        before, after = adapter.predict(batch), loaded.predict(batch)
    assert torch.equal(before.z_hat["cam0"], after.z_hat["cam0"])
    assert torch.equal(before.s_hat, after.s_hat)
