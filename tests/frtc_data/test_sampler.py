"""DelaySampler: exact indices, padding, masks, the delay distribution, determinism, shards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError
from frtc_data.sampler import DelaySampler
from frtc_data.sampler_dataset import DelayBatches
from tests.fixtures.latent_cache_factory import write_latent_cache

LENGTHS = [3, 6, 1, 10]  # episode 2 is too short for any delay
STARTS = np.array([0, 3, 9, 10])
CAM = "observation.images.front"


@pytest.fixture
def cache(tmp_path: Path) -> LatentCache:
    return LatentCache(write_latent_cache(tmp_path / "cache", LENGTHS))


def test_every_field_points_at_the_right_rows(cache: LatentCache) -> None:
    sampler = DelaySampler(cache, d_max=3, chunk_size=4, seed=1)
    b = sampler.batch(512)
    ep, d, h = b["episode_index"].numpy(), b["delay"].numpy(), b["frame_index"].numpy()
    start, length = STARTS[ep], np.array(LENGTHS)[ep]
    assert ((d >= 1) & (d <= 3)).all() and (h >= d).all() and (h <= length - 1).all()
    g_row, h_row = start + h - d, start + h
    z = b["z_stale"][CAM]
    assert z.shape == (512, 6, 4) and z.dtype == torch.float32
    np.testing.assert_array_equal(z[:, :, 0].numpy(), np.repeat(g_row[:, None], 6, 1))
    np.testing.assert_array_equal(z[0, :, 1].numpy(), np.arange(6))
    np.testing.assert_array_equal(b["z_future"][CAM][:, 0, 0].numpy(), h_row)
    np.testing.assert_array_equal(b["z_init"][CAM][:, 0, 0].numpy(), start)
    np.testing.assert_array_equal(b["s_stale"][:, 0].numpy(), g_row)
    np.testing.assert_array_equal(b["s_future"][:, 0].numpy(), h_row)
    np.testing.assert_array_equal(b["s_future"][:, 2].numpy(), h)
    j = np.arange(3)[None, :]
    mask = j < d[:, None]
    np.testing.assert_array_equal(b["committed_mask"].numpy(), mask)
    expected = np.where(mask, g_row[:, None] + j + 0.5, 0.0)
    np.testing.assert_array_equal(b["actions_committed"][:, :, 0].numpy(), expected)
    k = h[:, None] + np.arange(4)[None, :]
    pad = k > (length - 1)[:, None]
    np.testing.assert_array_equal(b["chunk_pad"].numpy(), pad)
    last = start[:, None] + np.minimum(k, (length - 1)[:, None])
    np.testing.assert_array_equal(b["chunk_future"][:, :, 0].numpy(), last + 0.5)


def test_single_short_episode_exact_tuple(tmp_path: Path) -> None:
    cache = LatentCache(write_latent_cache(tmp_path / "c", [3], episode_ids=[7]))
    sampler = DelaySampler(cache, d_max=2, chunk_size=3)
    b = sampler.batch(200)
    pairs = set(zip(b["delay"].tolist(), b["frame_index"].tolist(), strict=True))
    assert pairs == {(1, 1), (1, 2), (2, 2)}  # every valid (d, h), nothing else
    row = int(np.flatnonzero(b["delay"].numpy() == 2)[0])
    assert b["episode_index"][row].item() == 7
    assert b["actions_committed"][row, :, 0].tolist() == [0.5, 1.5]
    assert b["chunk_future"][row, :, 0].tolist() == [2.5, 2.5, 2.5]  # a[2], then padded
    assert b["chunk_pad"][row].tolist() == [False, True, True]
    assert b["z_stale"][CAM][row, 0, 0].item() == 0.0


def test_delay_uniform_and_episodes_in_proportion_to_handoffs(cache: LatentCache) -> None:
    sampler = DelaySampler(cache, d_max=3, chunk_size=2, seed=3)
    idx = sampler.indices(60000, step=0)
    counts = np.bincount(idx.delay, minlength=4)[1:]
    np.testing.assert_allclose(counts / 60000, 1 / 3, atol=0.01)
    assert 2 not in set(idx.episode.tolist())
    for d in (1, 2, 3):
        valid = np.maximum(np.array(LENGTHS) - d, 0)
        share = np.bincount(idx.episode[idx.delay == d], minlength=4) / (idx.delay == d).sum()
        np.testing.assert_allclose(share, valid / valid.sum(), atol=0.015)
    in_ep3 = idx.handoff[(idx.episode == 3) & (idx.delay == 3)]  # h ~ U[3, 9]
    np.testing.assert_allclose(np.bincount(in_ep3)[3:] / in_ep3.size, 1 / 7, atol=0.02)


def test_deterministic_and_exactly_resumable(cache: LatentCache) -> None:
    a = DelaySampler(cache, d_max=3, chunk_size=2, seed=5)
    first = [a.batch(8)["frame_index"] for _ in range(3)]
    state = a.state_dict()
    rest = [a.batch(8)["frame_index"] for _ in range(2)]
    b = DelaySampler(cache, d_max=3, chunk_size=2, seed=5)
    assert all(torch.equal(x, b.batch(8)["frame_index"]) for x in first)
    c = DelaySampler(cache, d_max=3, chunk_size=2, seed=5)
    c.load_state_dict(state)
    assert all(torch.equal(x, c.batch(8)["frame_index"]) for x in rest)
    c.set_epoch(1)
    other = c.indices(64, 0)
    assert not np.array_equal(other.handoff, a.indices(64, 0, epoch=0).handoff)
    wrong = DelaySampler(cache, d_max=2, chunk_size=2, seed=5)
    with pytest.raises(ValueError, match="d_max=3"):
        wrong.load_state_dict(state)


def test_ranks_draw_disjoint_shards_that_cover_everything(cache: LatentCache) -> None:
    seen = []
    for rank in (0, 1):
        s = DelaySampler(cache, d_max=3, chunk_size=2, rank=rank, world_size=2)
        idx = s.indices(20000, 0)
        assert (idx.handoff % 2 == rank).all()
        seen.append(
            set(zip(idx.episode.tolist(), idx.handoff.tolist(), idx.delay.tolist(), strict=True))
        )
    everything = {(e, h, d) for e, n in enumerate(LENGTHS) for d in (1, 2, 3) for h in range(d, n)}
    assert not seen[0] & seen[1]
    assert seen[0] | seen[1] == everything


def test_bfloat16_latents_are_decoded(tmp_path: Path) -> None:
    cams = {"a": ((1, 2), 3, "bfloat16"), "b": ((2, 2), 3, "float16")}
    cache = LatentCache(write_latent_cache(tmp_path / "c", [5, 5], cameras=cams))
    b = DelaySampler(cache, d_max=2, chunk_size=2).batch(16)
    assert b["z_stale"]["a"].dtype == torch.float32 and b["z_stale"]["a"].shape == (16, 2, 3)
    np.testing.assert_array_equal(b["z_future"]["a"][:, 0, 0].numpy(),
                                  (5 * b["episode_index"] + b["frame_index"]).numpy())  # fmt: skip
    assert b["z_stale"]["b"][:, 0, 2].eq(1.0).all()
    native = DelaySampler(cache, d_max=2, chunk_size=2, latent_output="native").batch(4)
    assert native["z_stale"]["a"].dtype == torch.bfloat16
    assert native["z_stale"]["b"].dtype == torch.float16


def test_episode_subset(cache: LatentCache) -> None:
    idx = DelaySampler(cache, d_max=2, chunk_size=2, episodes=[1]).indices(300, 0)
    assert set(idx.episode.tolist()) == {1}


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"d_max": 10}, FrtcUserError, "no handoff with delay 10"),
        ({"episodes": [9]}, FrtcUserError, "episode 9 is not in the latent cache"),
        ({"rank": 2, "world_size": 2}, ValueError, "rank must be in"),
        ({"d_max": 0}, ValueError, "d_max must be a positive integer, got 0"),
        ({"latent_output": "fp8"}, ValueError, "latent_output"),
    ],
)
def test_bad_arguments(cache: LatentCache, kwargs: dict, error: type, message: str) -> None:
    options = {"d_max": 2, "chunk_size": 2, **kwargs}
    with pytest.raises(error, match=message):
        DelaySampler(cache, **options)


def test_worker_dataset_reproduces_the_sampler_stream(cache: LatentCache) -> None:
    ds = DelayBatches(cache.root, batch_size=4, d_max=3, chunk_size=2, seed=2, start_step=1,
                      num_batches=5)  # fmt: skip
    loader = DataLoader(ds, batch_size=None, num_workers=2)
    got = [b["frame_index"] for b in loader]
    ref = DelaySampler(cache, d_max=3, chunk_size=2, seed=2)
    assert len(got) == 5
    for step, frames in enumerate(got, start=1):
        assert torch.equal(frames, ref.draw(4, step)["frame_index"])


def test_reused_buffers_never_overwrite_a_live_batch(cache: LatentCache) -> None:
    sampler = DelaySampler(cache, d_max=3, chunk_size=2, seed=9)
    kept = [sampler.batch(16) for _ in range(6)]  # more live batches than the pool holds
    for step, batch in enumerate(kept):
        again = sampler.draw(16, step)
        assert torch.equal(batch["z_stale"][CAM], again["z_stale"][CAM])
        assert torch.equal(batch["z_init"][CAM], again["z_init"][CAM])
    first = sampler.batch(16)["z_future"][CAM].clone()
    del kept
    assert torch.equal(sampler.draw(16, 6)["z_future"][CAM], first)


def test_batches_carry_each_tuples_task_and_old_caches_read_as_no_task(tmp_path) -> None:
    tasks = ["stack the cups", "wipe the table", "stack the cups"]
    root = write_latent_cache(tmp_path / "tasks", [10, 8, 9], tasks=tasks)
    batch = DelaySampler(root, d_max=3, chunk_size=4, seed=2).batch(32)
    assert batch["task"] == [tasks[e] for e in batch["episode_index"].tolist()]
    assert set(batch["task"]) == set(tasks)
    old = write_latent_cache(tmp_path / "old", [10, 8])  # written before tasks were recorded
    assert LatentCache(old).tasks == [""]
    assert DelaySampler(old, d_max=3, chunk_size=4).batch(5)["task"] == [""] * 5
    workers = DataLoader(DelayBatches(root, batch_size=6, d_max=3, chunk_size=4, seed=2,
                                      num_batches=1), batch_size=None, num_workers=1)  # fmt: skip
    assert (
        next(iter(workers))["task"]
        == DelaySampler(root, d_max=3, chunk_size=4, seed=2).draw(6, 0)["task"]
    )
