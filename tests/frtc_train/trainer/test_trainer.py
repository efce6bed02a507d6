"""The trainer: debug recipe end to end, exact resume, atomic pickle-free checkpoints, eval."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from torch import nn

from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.adapter import FutureRTCAdapter, count_parameters
from frtc_train.cli.main import main
from frtc_train.policies.base import register_policy
from frtc_train.recipe import load_recipe
from frtc_train.trainer import checkpoint
from frtc_train.trainer.loop import check_finite_loss, run
from tests.fixtures.latent_cache_factory import write_latent_cache

DEBUG = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"
CAMS = {
    "observation.images.front": ((2, 3), 8, "float16"),
    "observation.images.wrist": ((2, 2), 8, "bfloat16"),
}


class TinyPolicy(nn.Module):
    """A small real frozen flow policy (FrozenPolicy protocol) for L_policy in tests."""

    def __init__(self) -> None:
        super().__init__()
        self.cameras = list(CAMS)
        self.chunk_size, self.action_dim, self.state_dim = 4, 2, 3
        torch.manual_seed(7)
        self.net = nn.Sequential(nn.Linear(2 + 1 + 8 * 2 + 3, 16), nn.Tanh(), nn.Linear(16, 2))
        self.requires_grad_(False)

    def encode(self, images: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        raise NotImplementedError("the trainer never encodes images")

    def velocity(self, x_tau, tau, latents, state, *, task=None):  # type: ignore[no-untyped-def]
        ctx = torch.cat([latents[k].mean(1) for k in self.cameras] + [state], -1)
        h = x_tau.shape[1]
        per_step = [x_tau, tau[:, None, None].expand(-1, h, 1), ctx[:, None].expand(-1, h, -1)]
        return self.net(torch.cat(per_step, -1))

    def sample(self, latents, state, noise, steps, *, task=None):  # type: ignore[no-untyped-def]
        raise NotImplementedError

    def to_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        return chunk / 3.0

    def from_policy_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        return chunk * 3.0


@register_policy("tiny_test")
def _build_tiny(checkpoint: Path, device: str = "cpu") -> TinyPolicy:
    return TinyPolicy().to(device)


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cache") / "cache"
    return write_latent_cache(root, [12, 10, 9], cameras=CAMS, values="random", seed=3)


def cli(cache: Path, out: Path, *extra: str) -> int:
    return main([str(DEBUG), f"data.cache={cache}", f"output_dir={out}", *extra])


def weights(out: Path, step: int) -> dict[str, torch.Tensor]:
    return load_file(str(out / "checkpoints" / f"step_{step:08d}" / checkpoint.WEIGHTS_FILE))


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_debug_recipe_trains_two_steps_then_resumes_to_four(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli(cache, out, "train.steps=2") == 0
    assert [r["step"] for r in rows(out / "train.jsonl")] == [1, 2]
    assert cli(cache, out, "train.steps=4") == 0
    train = rows(out / "train.jsonl")
    assert [r["step"] for r in train] == [1, 2, 3, 4]
    assert {"loss", "state", "obs", "lr", "it_s", "data_wait", "grad_norm"} <= train[-1].keys()
    assert sorted(p.name for p in checkpoint.list_checkpoints(out / "checkpoints")) == [
        "step_00000002", "step_00000004",
    ]  # fmt: skip
    assert (out / "checkpoints" / "latest").read_text().strip() == "step_00000004"
    assert load_recipe(out / "recipe.yaml").train.steps == 4  # the resolved recipe is saved
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))
    adapter = FutureRTCAdapter.from_pretrained(out / "model")  # the exported adapter loads
    for key, value in adapter.state_dict().items():
        assert torch.equal(value, weights(out, 4)[key]), key


def test_exact_resume_is_bitwise(cache: Path, tmp_path: Path) -> None:
    """4 steps straight == 2 steps, a restart, 2 more (with L_policy's noise in play)."""
    policy = ["policy.backend=tiny_test", "policy.checkpoint=unused", "loss.policy=10"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert cli(cache, straight, *policy) == 0
    assert cli(cache, split, *policy, "train.stop_at=2") == 0
    assert not (split / "checkpoints" / "step_00000004").exists()
    assert cli(cache, split, *policy) == 0
    a, b = weights(straight, 4), weights(split, 4)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], weights(straight, 2)[k]) for k in a)  # it did train
    assert rows(straight / "train.jsonl")[-1]["policy"] == rows(split / "train.jsonl")[-1]["policy"]
    opt_a = load_file(str(straight / "checkpoints/step_00000004/optimizer.safetensors"))
    opt_b = load_file(str(split / "checkpoints/step_00000004/optimizer.safetensors"))
    assert all(torch.equal(opt_a[k], opt_b[k]) for k in opt_a)


def test_checkpoints_hold_no_pickle_and_name_their_parts(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli(cache, out, "train.steps=2") == 0
    folder = out / "checkpoints" / "step_00000002"
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    assert files == [
        "model/adapter.safetensors", "model/adapter_config.json", "optimizer.safetensors",
        "rng_rank0.safetensors", "trainer_state.json", "weights.safetensors",
    ]  # fmt: skip
    state = json.loads((folder / "trainer_state.json").read_text())
    assert state["step"] == 2 and state["task"]["sampler"]["step"] == 2
    assert state["optimizer"]["param_groups"][0]["betas"] == [0.9, 0.999]


def test_interrupted_checkpoint_is_ignored(cache: Path, tmp_path: Path) -> None:
    """A crash mid-write leaves only a .tmp- folder; resume=auto uses the last complete one."""
    out = tmp_path / "run"
    assert cli(cache, out, "train.steps=2") == 0
    root = out / "checkpoints"
    (root / ".tmp-step_00000003").mkdir()
    (root / ".tmp-step_00000003" / "weights.safetensors").write_bytes(b"partial")
    (root / "latest").write_text("step_00000003\n")  # even a wrong pointer falls back
    assert checkpoint.latest_checkpoint(root) == root / "step_00000002"
    assert cli(cache, out, "train.steps=3") == 0
    assert rows(out / "train.jsonl")[-1]["step"] == 3


def test_a_checkpoint_moved_aside_by_a_killed_rewrite_is_put_back(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Killed between moving the old step_N aside and the new one in: step_N is resumed."""
    out = tmp_path / "run"
    assert cli(cache, out, "train.steps=4") == 0
    root = out / "checkpoints"
    (root / "step_00000004").replace(root / ".old-step_00000004")  # what the kill leaves
    (root / ".tmp-step_00000004").mkdir()  # the new copy, maybe incomplete
    capsys.readouterr()
    assert cli(cache, out, "train.steps=6") == 0
    assert "at step 4" in capsys.readouterr().out  # not step 2, the older checkpoint
    assert rows(out / "train.jsonl")[-1]["step"] == 6
    assert not list(root.glob(".old-step_*")) and not list(root.glob(".tmp-step_*"))


def test_resume_never_refuses_an_existing_run(cache: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert cli(cache, out, "train.steps=1") == 0
    recipe = load_recipe(DEBUG, [f"data.cache={cache}", f"output_dir={out}", "resume=never"])
    with pytest.raises(FrtcUserError, match="already holds checkpoints"):
        run(recipe)


def test_policy_loss_without_a_policy_is_a_clear_error(
    cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli(cache, tmp_path / "run", "loss.policy=10") == 2
    err = capsys.readouterr().err
    assert "no frozen policy is configured" in err and "loss.policy=0" in err


def test_a_cache_with_non_finite_state_is_refused_naming_the_value(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_latent_cache(tmp_path / "cache", [12, 10, 9], cameras=CAMS, values="random")
    state = np.load(root / "state.npy")
    state[14, 1] = np.nan  # one reading of one joint, as a driver's NaN would give
    np.save(root / "state.npy", state)
    assert cli(root, tmp_path / "run", "train.steps=2") == 2
    err = capsys.readouterr().err
    assert "1 non-finite state values (the first: episode 1, frame 2, dimension 1)" in err
    assert not (tmp_path / "run" / "model").exists()


def test_a_loss_that_is_not_finite_stops_the_run() -> None:
    check_finite_loss({"loss": 0.5, "state": 0.1}, 10, Path("/nonexistent"))
    with pytest.raises(FrtcUserError, match=r"diverged: the loss is nan at step 7 \(not finite: "
                       r"loss, obs\); no checkpoint was written"):  # fmt: skip
        check_finite_loss({"loss": float("nan"), "obs": float("inf"), "state": 0.1}, 7,
                          Path("/nonexistent"))  # fmt: skip


def test_untrained_adapter_evaluates_to_its_baselines(cache: Path, tmp_path: Path) -> None:
    """Held-out rows per delay; an identity adapter (lr 0) scores its baselines exactly."""
    out = tmp_path / "run"
    assert (
        cli(cache, out, "train.steps=1", "optim.lr=0", "optim.final_lr=0", "train.eval_every=1")
        == 0
    )
    evaluated = rows(out / "eval.jsonl")
    assert [r["delay"] for r in evaluated] == [1, 2, 3, 4, "all"]
    assert sum(r["n"] for r in evaluated[:-1]) == evaluated[-1]["n"] == 2 * 16
    for row in evaluated:
        assert row["latent_mse"] == pytest.approx(row["latent_mse_stale"], rel=1e-6)
        assert row["state_mse"] == pytest.approx(row["state_mse_rollforward"], rel=1e-6)
        assert row["latent_mse_stale"] > 0


def test_data_workers_give_the_same_training(cache: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "inline", tmp_path / "workers"
    assert cli(cache, a, "train.steps=2") == 0
    assert cli(cache, b, "train.steps=2", "train.num_workers=1") == 0
    wa, wb = weights(a, 2), weights(b, 2)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_info_prints_parameters_and_latency(
    cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["info", str(DEBUG), f"data.cache={cache}", "--repeats", "2"]) == 0
    printed = capsys.readouterr().out
    recipe = load_recipe(DEBUG, [f"data.cache={cache}"])
    from frtc_train.cli.info import adapter_config

    expected = count_parameters(FutureRTCAdapter(adapter_config(recipe.task)))
    assert f"parameters  {expected:,}" in printed
    assert "latency" in printed and "ms per forward" in printed
    assert "observation.images.front 2x3x8" in printed


def test_info_reads_camera_short_names_and_checks_as_training_does(
    cache: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``data.cameras`` short names (as docs/training.md allows) resolve as in training; a
    roll-forward that does not fit the action space, a device that is not one and a batch of 0
    are one-line errors (exit 2), not tracebacks."""
    base = ["info", str(DEBUG), f"data.cache={cache}", "--repeats", "1"]
    assert main([*base, "data.cameras=[wrist, front]"]) == 0
    printed = capsys.readouterr().out
    assert "cameras [observation.images.wrist 2x2x8, observation.images.front 2x3x8]" in printed
    for extra, message in [
        (["data.action_space=delta"], "data.action_space is delta but adapter.rollforward.mode"),
        (["--device", "gpu"], "device 'gpu' is not a torch device"),
        (["--batch", "0"], "--batch: expected an integer >= 1, got 0"),
    ]:
        with pytest.raises(SystemExit) if extra[0] == "--batch" else contextlib.nullcontext():
            assert main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert message in err[-1] and "Traceback" not in "".join(err), (extra, err)


def test_bf16_autocast_trains(cache: Path, tmp_path: Path) -> None:
    """precision=bf16 (CUDA's default) trains; short camera names; the progress bar."""
    out = tmp_path / "run"
    assert cli(cache, out, "train.steps=1", "precision=bf16", "train.progress=true",
               "data.cameras=[wrist, observation.images.front]") == 0  # fmt: skip
    adapter = FutureRTCAdapter.from_pretrained(out / "model")
    assert adapter.config.camera_keys == ["observation.images.wrist", "observation.images.front"]
    row = rows(out / "train.jsonl")[-1]
    assert row["loss"] is not None and 0 < row["loss"] < 100


def test_policy_loss_through_the_demo_backend(tmp_path: Path) -> None:
    """kind adapter with L_policy through the real demo policy (loaded by the registry)."""
    demo = pytest.importorskip("frtc_train.policies.demo_policy.model")
    from frtc_data.encoders.demo import DemoEncoderConfig

    cams = {"observation.images.scene": ((2, 2), 8, "float16"),
            "observation.images.wrist": ((2, 2), 8, "float16")}  # fmt: skip
    torch.manual_seed(0)
    net = demo.DemoPolicyNet(
        DemoEncoderConfig(cameras=list(cams), image_size=[16, 16], grid=[2, 2], dim=8,
                          widths=[8]),
        demo.DemoPolicyConfig(state_dim=4, action_dim=4, chunk_size=4, keypoints=4, pooled=4,
                              context=16, hidden=16, depth=1, time_dim=8),
    )  # fmt: skip
    folder = demo.save_demo_policy(net, tmp_path / "policy")
    identity = demo.build_demo_policy(folder, device="cpu").encoder_identity()
    assert build_encoder("demo", folder).identity() == identity  # what cache-latents records
    cache = write_latent_cache(tmp_path / "cache", [12, 10, 9], cameras=cams, state_dim=4,
                               action_dim=4, values="random", seed=5, encoder=identity)  # fmt: skip
    policy = ["policy.backend=demo", f"policy.checkpoint={folder}", "loss.policy=10"]
    assert cli(cache, tmp_path / "run", *policy, "train.steps=2") == 0
    exported = FutureRTCAdapter.from_pretrained(tmp_path / "run" / "model")
    assert exported.config.encoder_identity() == identity
    row = rows(tmp_path / "run" / "train.jsonl")[-1]
    assert row["policy"] > 0 and row["loss"] > row["state"] + row["obs"]
    with pytest.raises(FrtcUserError, match=r"set data\.chunk_size=4"):
        run(load_recipe(DEBUG, [f"data.cache={cache}", f"output_dir={tmp_path / 'bad'}",
                                *policy, "data.chunk_size=6"]))  # fmt: skip
    # a cache of another robot's widths is refused before training, naming both
    wide = write_latent_cache(tmp_path / "wide", [12, 10, 9], cameras=cams, state_dim=7,
                              action_dim=4, values="random", seed=5, encoder=identity)  # fmt: skip
    with pytest.raises(FrtcUserError, match=r"has state width 7 but the frozen policy .* reads 4"):
        run(load_recipe(DEBUG, [f"data.cache={wide}", f"output_dir={tmp_path / 'bad1'}",
                                *policy]))  # fmt: skip
    # a cache of another encoder's latents is refused, naming both encoders
    other = write_latent_cache(tmp_path / "pixels", [12, 10, 9], cameras=cams, state_dim=4,
                               action_dim=4, values="random", seed=5)  # fmt: skip
    with pytest.raises(FrtcUserError, match=r"made with encoder pixels .* uses encoder demo"):
        run(load_recipe(DEBUG, [f"data.cache={other}", f"output_dir={tmp_path / 'bad2'}",
                                *policy]))  # fmt: skip


def test_native_latents_become_the_same_float32_batch(cache: Path) -> None:
    """On CUDA batches carry 16-bit latents; on the device they equal the float32 path."""
    from frtc_data.sampler import DelaySampler
    from frtc_train.adapter.task import float_latents

    kw = {"d_max": 4, "chunk_size": 4, "seed": 2}
    wide = DelaySampler(cache, **kw).draw(8, 3)
    native = DelaySampler(cache, latent_output="native", **kw).draw(8, 3)
    assert native["z_stale"]["observation.images.wrist"].dtype == torch.bfloat16
    native = float_latents(native)
    for key in ("z_stale", "z_future", "z_init"):
        for cam, value in wide[key].items():
            assert native[key][cam].dtype == torch.float32
            assert torch.equal(native[key][cam], value)


def test_held_out_episodes_too_short_for_d_max_say_they_are_the_held_out_split(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_latent_cache(tmp_path / "cache", [12, 10, 3], cameras=CAMS, values="random")
    assert cli(root, tmp_path / "run", "data.d_max=3", "data.eval_episodes=[2]") == 2
    err = capsys.readouterr().err
    assert "the held-out episodes (2; data.eval_episodes): d_max 3 is too large" in err
    assert "use d_max <= 2 (data.d_max in a recipe)" in err  # the 3-frame episode fits d = 2
    assert err.strip().endswith("or hold out longer episodes")
