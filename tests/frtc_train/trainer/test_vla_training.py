"""The path a VLA team takes, on the tiny SmolVLA / pi0.5 (issue 11), through the public commands.

A two-task LeRobot dataset -> ``frtc-data cache-latents --encoder smolvla|pi05`` ->
``frtc-train recipes/<backend>_adapter.yaml`` (scaled down by overrides) with ``L_policy`` on:
it trains, resumes, exports; every tuple's teacher and student get the tuple's own instruction;
the exported adapter is refused by the runtime next to another encoder's policy.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from frtc_data.cache.format import LatentCache
from frtc_data.errors import FrtcUserError

RECIPES = Path(__file__).resolve().parents[3] / "recipes"
TASKS = ("pick up the red cube", "open the top drawer", "pick up the red cube")
LENGTHS = (9, 8, 7)
SMALL = [  # the paper-sized recipe scaled to a CPU smoke run
    "device=cpu", "precision=fp32", "train.steps=2", "train.batch_size=8", "train.log_every=1",
    "train.checkpoint_every=1", "train.eval_every=1", "train.num_workers=0",
    "train.progress=false", "optim.warmup_steps=1", "data.d_max=3", "data.chunk_size=8",
    "data.eval_episodes=1", "adapter.hidden=16", "adapter.motion_dim=16",
    "adapter.motion_layers=1", "adapter.motion_heads=2", "adapter.synth_dim=8",
    "adapter.fuse_blocks=1", "adapter.scm_hidden=16", "adapter.scm_layers=2", "eval.batches=1",
    "eval.batch_size=4",
]  # fmt: skip

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.fixtures.dataset_factory import make_lerobot_dataset

    root = tmp_path_factory.mktemp("vla-ds") / "ds"
    cams = {"front": (24, 40), "wrist": (24, 40)}
    return make_lerobot_dataset(
        root, episode_lengths=LENGTHS, cameras=cams, state_dim=6, action_dim=5, tasks=TASKS
    )


def _checkpoint(backend: str, folder: Path) -> Path:
    from frtc_train.testing.tiny_vla import build_tiny_pi05, build_tiny_smolvla

    build = build_tiny_pi05 if backend == "pi05" else build_tiny_smolvla
    return build(folder / backend / "pretrained_model")


@pytest.fixture(scope="module")
def built(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    """backend -> (checkpoint, cache), caches written by the ``cache-latents`` command."""
    from frtc_data.cli.main import main as frtc_data

    root = tmp_path_factory.mktemp("vla")
    out = {}
    for backend in ("smolvla", "pi05"):
        checkpoint = _checkpoint(backend, root)
        cache = root / f"cache-{backend}"
        argv = ["cache-latents", str(dataset), "--encoder", backend, "--checkpoint",
                str(checkpoint), "--output", str(cache), "--device", "cpu",
                "--no-progress"]  # fmt: skip
        assert frtc_data(argv) == 0
        out[backend] = (checkpoint, cache)
    return out


class Received:
    """Records, per velocity call of the backend, the instructions it got and whose tuples."""

    def __init__(self) -> None:
        self.calls: list[tuple[list[str], list[int]]] = []
        self.episodes: list[int] = []


@pytest.fixture
def received(monkeypatch: pytest.MonkeyPatch) -> Iterator[Received]:
    """Spy (calling through) on ``policy_loss`` (the batch) and the backend's ``velocity``."""
    from frtc_train.adapter import losses
    from frtc_train.policies.lerobot_vla import LeRobotVLABackend

    seen = Received()
    real_loss, real_velocity = losses.policy_loss, LeRobotVLABackend.velocity

    def policy_loss(policy: Any, out: Any, batch: dict[str, Any], **kw: Any) -> torch.Tensor:
        seen.episodes = [int(e) for e in batch["episode_index"]]
        return real_loss(policy, out, batch, **kw)

    def velocity(self: Any, *args: Any, task: Any = None, **kw: Any) -> torch.Tensor:
        seen.calls.append((list(task) if task is not None else [], list(seen.episodes)))
        return real_velocity(self, *args, task=task, **kw)

    monkeypatch.setattr(losses, "policy_loss", policy_loss)
    monkeypatch.setattr(LeRobotVLABackend, "velocity", velocity)
    yield seen


def _train(backend: str, checkpoint: Path, cache: Path, out: Path, *extra: str) -> int:
    from frtc_train.cli.main import main as frtc_train

    recipe = RECIPES / f"{backend}_adapter.yaml"
    argv = [str(recipe), f"data.cache={cache}", f"output_dir={out}",
            f"policy.checkpoint={checkpoint}", "loss.policy=10", *SMALL, *extra]  # fmt: skip
    return frtc_train(argv)


def test_the_cache_carries_each_frames_task(built: dict[str, tuple[Path, Path]]) -> None:
    cache = LatentCache(built["smolvla"][1])
    assert cache.manifest.tasks == ["pick up the red cube", "open the top drawer"]
    episode = np.asarray(cache.episode_index)
    assert cache.task_of(np.flatnonzero(episode == 1)) == ["open the top drawer"] * LENGTHS[1]
    assert set(cache.task_of(np.flatnonzero(episode != 1))) == {"pick up the red cube"}


@pytest.mark.parametrize("backend", ["pi05", "smolvla"])
def test_adapter_with_policy_loss_trains_resumes_and_exports(
    backend: str, built: dict[str, tuple[Path, Path]], tmp_path: Path, received: Received
) -> None:
    """pi0.5's corrected state requires gradients (the SCM is on); its processor needs a leaf."""
    checkpoint, cache = built[backend]
    out = tmp_path / "run"
    assert _train(backend, checkpoint, cache, out, "train.stop_at=1") == 0
    assert _train(backend, checkpoint, cache, out) == 0  # resumes at step 1, ends at 2
    rows = [json.loads(r) for r in (out / "train.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if "policy" in r]
    assert [r["step"] for r in train_rows][-2:] == [1, 2]
    assert all(np.isfinite(r["policy"]) and r["policy"] > 0 for r in train_rows)
    from frtc_train.adapter import FutureRTCAdapter

    adapter = FutureRTCAdapter.from_pretrained(out / "model")
    assert adapter.config.encoder_identity() == LatentCache(cache).manifest.encoder
    # each tuple's teacher and student were conditioned on that tuple's own instruction
    assert received.calls and len(received.calls) % 2 == 0
    for tasks, episodes in received.calls:
        assert tasks == [TASKS[e] for e in episodes]
    assert {t for tasks, _ in received.calls for t in tasks} == set(TASKS[:2])


def test_runtime_refuses_an_adapter_of_another_encoder(
    built: dict[str, tuple[Path, Path]], tmp_path: Path
) -> None:
    from frtc_train.adapter import FutureRTCAdapter
    from frtc_train.policies.base import build_policy
    from frtc_train.runtime.futurertc import FutureRTCRuntime

    checkpoint, cache = built["pi05"]
    assert _train("pi05", checkpoint, cache, tmp_path / "run", "train.steps=1") == 0
    adapter = FutureRTCAdapter.from_pretrained(tmp_path / "run" / "model")
    smolvla = build_policy("smolvla", built["smolvla"][0], device="cpu")
    with pytest.raises(FrtcUserError, match=r"adapter was made with encoder pi05 .* smolvla"):
        FutureRTCRuntime(smolvla, adapter, execute=4, delay=2)
    pi05 = build_policy("pi05", checkpoint, device="cpu")
    runtime = FutureRTCRuntime(pi05, adapter, execute=4, delay=2)
    frames = {k: np.zeros((24, 40, 3), np.uint8) for k in pi05.cameras}
    state, committed = np.zeros(6), np.zeros((2, 5))
    # the task is an argument of each call: same noise, another instruction, another chunk
    a = runtime.next_chunk(frames, state, committed, task="open the top drawer")
    runtime.reset(seed=0)
    b = runtime.next_chunk(frames, state, committed, task="pick up the red cube")
    runtime.reset(seed=0)
    c = runtime.next_chunk(frames, state, committed, task="open the top drawer")
    assert np.array_equal(a.actions, c.actions)
    assert not np.allclose(b.actions, c.actions)


def test_training_refuses_a_cache_of_another_encoder(
    built: dict[str, tuple[Path, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint = built["pi05"][0]
    assert _train("pi05", checkpoint, built["smolvla"][1], tmp_path / "run") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "encoder smolvla" in err[0] and "encoder pi05" in err[0], err


def test_a_renamed_smolvla_fine_tune_trains_and_runs_on_the_dataset_cameras(
    dataset: Path, tmp_path: Path
) -> None:
    """SmolVLA's base cameras ``camera1..3`` fine-tuned on the dataset's ``front``/``wrist``
    (``lerobot-train --rename_map``): cache-latents, frtc-train with ``L_policy`` and the
    runtime all take the dataset's camera names; ``camera3`` is never asked for."""
    from frtc_data.cli.main import main as frtc_data
    from frtc_train.adapter import FutureRTCAdapter
    from frtc_train.policies.base import build_policy
    from frtc_train.runtime.futurertc import FutureRTCRuntime
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    front, wrist = "observation.images.front", "observation.images.wrist"
    base = tuple(f"observation.images.camera{i}" for i in (1, 2, 3))
    checkpoint = build_tiny_smolvla(
        tmp_path / "ckpt", cameras=base, rename_map={front: base[0], wrist: base[1]},
        dataset_cameras=(front, wrist),
    )  # fmt: skip
    cache = tmp_path / "cache"
    argv = ["cache-latents", str(dataset), "--encoder", "smolvla", "--checkpoint",
            str(checkpoint), "--output", str(cache), "--device", "cpu",
            "--no-progress"]  # fmt: skip
    assert frtc_data(argv) == 0
    assert LatentCache(cache).cameras == [front, wrist]
    assert _train("smolvla", checkpoint, cache, tmp_path / "run") == 0
    adapter = FutureRTCAdapter.from_pretrained(tmp_path / "run" / "model")
    assert adapter.config.camera_keys == [front, wrist]
    policy = build_policy("smolvla", checkpoint, device="cpu")
    runtime = FutureRTCRuntime(policy, adapter, execute=4, delay=2)
    frames = {k: np.zeros((24, 40, 3), np.uint8) for k in (front, wrist)}
    chunk = runtime.next_chunk(frames, np.zeros(6), np.zeros((2, 5)), task="stack")
    assert np.isfinite(chunk.actions).all() and chunk.actions.shape[1] == 5


def test_cache_latents_refuses_a_dataset_of_another_state_width(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A checkpoint trained on a 7-joint arm and a 6-joint dataset: refused before any latent
    is written (its adapter could never train with L_policy nor be served)."""
    from frtc_data.cli.main import main as frtc_data
    from frtc_train.testing.tiny_vla import build_tiny_smolvla

    checkpoint = build_tiny_smolvla(tmp_path / "ckpt", state_dim=7)
    cache = tmp_path / "cache"
    argv = ["cache-latents", str(dataset), "--encoder", "smolvla", "--checkpoint",
            str(checkpoint), "--output", str(cache), "--device", "cpu",
            "--no-progress"]  # fmt: skip
    assert frtc_data(argv) == 2
    err = capsys.readouterr().err
    assert "reads a state of 7 values but the dataset's observation.state has 6" in err, err
    assert not cache.exists()
