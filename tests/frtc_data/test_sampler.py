"""DelaySampler: exact indices, padding, masks, the delay distribution, determinism, shards."""

from __future__ import annotations

import json
import pickle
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
        (
            {"d_max": 10},
            FrtcUserError,
            "d_max 10 is too large for these episodes: the longest of the 4 chosen episodes",
        ),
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


def test_cameras_by_key_short_name_or_one_string(tmp_path: Path) -> None:
    cams = {"observation.images.front": ((1, 2), 3, "float16"),
            "observation.images.wrist": ((1, 2), 3, "float16")}  # fmt: skip
    root = write_latent_cache(tmp_path / "c", [5, 5], cameras=cams)
    one = DelaySampler(root, d_max=2, chunk_size=2, cameras="observation.images.wrist")
    assert one.cameras == ["observation.images.wrist"]  # a string is one camera, not letters
    assert DelaySampler(root, d_max=2, chunk_size=2, cameras=["front"]).cameras == [CAM]
    with pytest.raises(ValueError, match="cameras is empty"):
        DelaySampler(root, d_max=2, chunk_size=2, cameras=[])
    with pytest.raises(FrtcUserError, match=r"camera 'fornt' .*did you mean 'front'"):
        DelaySampler(root, d_max=2, chunk_size=2, cameras=["fornt"])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"episodes": [1.5]}, "episode must be an integer >= 0, got 1.5"),  # was episode 1
        ({"episodes": 3}, "episodes must be a list of episode indices, got 3"),
        ({"rank": 0.5, "world_size": 2}, r"rank must be in \[0, 2\) \(an integer\), got 0.5"),
        ({"d_max": True}, "d_max must be a positive integer, got True"),
    ],
)
def test_non_integer_arguments_are_refused_not_truncated(
    cache: LatentCache, kwargs: dict, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        DelaySampler(cache, **{"d_max": 2, "chunk_size": 2, **kwargs})


def test_bad_step_or_epoch_names_itself(cache: LatentCache) -> None:
    sampler = DelaySampler(cache, d_max=2, chunk_size=2, episodes=torch.tensor([1, 3]))
    assert sampler.episodes == [1, 3]
    for call, message in [
        (lambda: sampler.draw(2, -1), "step must be an integer >= 0, got -1"),
        (lambda: sampler.indices(2, 1.5), "step must be an integer >= 0, got 1.5"),
        (lambda: sampler.draw(2, 0, epoch=-1), "epoch must be an integer >= 0, got -1"),
        (lambda: sampler.set_epoch(-2), "epoch must be an integer >= 0, got -2"),
    ]:
        with pytest.raises(ValueError, match=message):
            call()


def test_a_pickled_sampler_reopens_the_cache_instead_of_copying_it(tmp_path: Path) -> None:
    cams = {CAM: ((4, 4), 64, "bfloat16")}
    root = write_latent_cache(tmp_path / "c", [400, 300], cameras=cams, values="random")
    sampler = DelaySampler(root, d_max=3, chunk_size=4, seed=4)
    sampler.batch(8)
    blob = pickle.dumps(sampler)
    assert len(blob) < 20_000 < (root / "latents" / f"{CAM}.npy").stat().st_size
    again = pickle.loads(blob)
    assert isinstance(again.cache.latents[CAM], np.memmap) and again.step == 1
    assert torch.equal(again.batch(8)["z_stale"][CAM], sampler.batch(8)["z_stale"][CAM])


def _unfinished(root: Path, written: list[int]) -> Path:
    """Turn a complete cache into one whose run stopped after ``written`` episodes."""
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["complete_episodes"] = []
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / ".progress").mkdir()
    for e in written:
        (root / ".progress" / f"episode-{e:06d}.npz").write_bytes(b"")
    return root


def test_an_unfinished_cache_opened_anyway_refuses_unwritten_episodes(tmp_path: Path) -> None:
    root = _unfinished(write_latent_cache(tmp_path / "c", LENGTHS), written=[1, 3])
    cache = LatentCache(root, require_complete=False)
    with pytest.raises(
        FrtcUserError, match=r"2 of the chosen episodes .* not written yet, e\.g\. \[0, 2\]"
    ):
        DelaySampler(cache, d_max=2, chunk_size=2)
    assert set(
        DelaySampler(cache, d_max=2, chunk_size=2, episodes=[1, 3])
        .batch(64)["episode_index"]
        .tolist()
    ) == {1, 3}
    ds = DelayBatches(cache, batch_size=4, d_max=2, chunk_size=2, episodes=[1, 3], num_batches=2)
    got = list(DataLoader(ds, batch_size=None, num_workers=1))  # the worker opens it the same way
    assert len(got) == len(ds) == 2


def test_a_cache_without_episodes_is_a_clear_error(tmp_path: Path) -> None:
    root = write_latent_cache(tmp_path / "c", [2])
    for name in ("state.npy", "action.npy", "episode_index.npy", "frame_index.npy"):
        np.save(root / name, np.load(root / name)[:0])
    np.save(root / "latents" / f"{CAM}.npy", np.load(root / "latents" / f"{CAM}.npy")[:0])
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["episodes"], manifest["complete_episodes"] = [], []
    (root / "manifest.json").write_text(json.dumps(manifest))
    for episodes in (None, [0]):
        with pytest.raises(FrtcUserError, match="has no episodes: build it from a dataset"):
            DelaySampler(root, d_max=1, chunk_size=1, episodes=episodes)


def test_worker_dataset_checks_its_arguments_in_the_parent(cache: LatentCache) -> None:
    base = {"batch_size": 4, "d_max": 2, "chunk_size": 2}
    for bad, message in [
        ({"batch_size": 0}, "batch_size must be a positive integer, got 0"),
        ({"start_step": -1}, "start_step must be an integer >= 0, got -1"),
        ({"epoch": -1}, "epoch must be an integer >= 0, got -1"),
        ({"num_batches": 2.5}, "num_batches must be an integer >= 0, got 2.5"),
    ]:
        with pytest.raises(ValueError, match=message):
            DelayBatches(cache.root, **{**base, **bad})
    endless = DelayBatches(cache, **base)  # an open LatentCache, as DelaySampler takes
    with pytest.raises(TypeError, match="endless"):
        len(endless)
    assert len(DataLoader(DelayBatches(cache, **base, num_batches=3), batch_size=None)) == 3


def test_a_camera_key_that_is_another_cameras_short_name_stays_itself(tmp_path: Path) -> None:
    """A dataset with cameras ``front`` and ``observation.images.front`` (another tool's
    names): ``front`` is its own camera, not the other's short name. The sampler used to read
    ``observation.images.front`` for it and drop a camera, so training stopped with
    ``z_stale has no latents of camera 'front'``."""
    cams = {"front": ((1, 2), 3, "float16"), CAM: ((1, 2), 3, "float16")}
    root = write_latent_cache(tmp_path / "c", [5, 5], cameras=cams)
    both = DelaySampler(root, d_max=2, chunk_size=2)
    assert both.cameras == ["front", CAM]
    batch = both.draw(4, step=0)
    assert sorted(batch["z_stale"]) == sorted(["front", CAM])
    assert batch["z_stale"]["front"][:, :, 2].eq(0).all()  # camera number 0: its own rows
    assert batch["z_stale"][CAM][:, :, 2].eq(1).all()
    assert DelaySampler(root, d_max=2, chunk_size=2, cameras=["front"]).cameras == ["front"]


def test_a_state_of_another_cache_is_refused_the_same_cache_elsewhere_loads(
    tmp_path: Path,
) -> None:
    from frtc_data.encoders.identity import EncoderIdentity

    first = write_latent_cache(tmp_path / "a", [6, 6])
    state = DelaySampler(first, d_max=2, chunk_size=2).state_dict()
    moved = write_latent_cache(tmp_path / "moved", [6, 6])  # the same content elsewhere
    DelaySampler(moved, d_max=2, chunk_size=2).load_state_dict(state)
    other_encoder = EncoderIdentity(name="demo", config={}, weights_sha256="ab")
    other = write_latent_cache(tmp_path / "b", [6, 6], encoder=other_encoder)
    with pytest.raises(ValueError, match=r"another latent cache .*differ in encoder name"):
        DelaySampler(other, d_max=2, chunk_size=2).load_state_dict(state)
