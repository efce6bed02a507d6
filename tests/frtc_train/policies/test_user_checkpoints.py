"""Checkpoint folders as users bring them, for both LeRobot backends (SmolVLA, pi0.5).

Each test copies a tiny random checkpoint (``frtc_train.testing.tiny_vla``), changes it the way
real folders differ (a training run's layout, a truncated download, a config from another
LeRobot version, a moved tokenizer, ...) and checks that frtc either loads it or refuses it with
one :class:`FrtcUserError` that names the problem, before anything is loaded or written.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from frtc_data.cli.main import main as frtc_data
from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_pi05, build_tiny_smolvla
from tests.fixtures.tiny_vla_folders import BUILDERS

FRAMES = torch.randint(0, 256, (2, 24, 40, 3), dtype=torch.uint8, generator=torch.Generator())


def copy_of(tiny: dict[str, Path], backend: str, folder: Path) -> Path:
    shutil.copytree(tiny[backend], folder)
    return folder


def edit_config(folder: Path, **changes: object) -> Path:
    config = json.loads((folder / "config.json").read_text())
    config.update(changes)
    (folder / "config.json").write_text(json.dumps(config))
    return folder


def encoded(backend: str, checkpoint: Path, **options: object) -> torch.Tensor:
    encoder = build_encoder(backend, checkpoint, **options)
    return encoder.encode(FRAMES, DEFAULT_CAMERAS[0])


def test_a_training_run_folder_is_read_from_its_last_pretrained_model(
    tiny: dict[str, Path], backend: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """LeRobot's ``<run>/checkpoints/<step>/pretrained_model`` with ``last`` -> the newest."""
    run = tmp_path / "train_output"
    step = copy_of(tiny, backend, run / "checkpoints" / "000200" / "pretrained_model").parent
    (run / "checkpoints" / "last").symlink_to(step.name)
    expected = encoded(backend, tiny[backend])
    for given in (run, run / "checkpoints", step, step / "pretrained_model" / "config.json"):
        torch.testing.assert_close(encoded(backend, given), expected, rtol=0, atol=0)
    assert f"using the LeRobot checkpoint {run}/checkpoints/last/pretrained_model" in (
        capsys.readouterr().err
    )
    policy = build_policy(backend, run, device="cpu")
    direct = build_policy(backend, tiny[backend], device="cpu")
    assert policy.encoder_identity() == direct.encoder_identity()


def test_a_folder_with_several_checkpoints_lists_them(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    for step in ("000100", "000200"):
        copy_of(tiny, backend, tmp_path / "checkpoints" / step / "pretrained_model")
    with pytest.raises(FrtcUserError, match="holds 2 LeRobot pretrained_model folders") as err:
        build_encoder(backend, tmp_path)
    assert "000100/pretrained_model" in str(err.value) and "pass the one to use" in str(err.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FrtcUserError, match="no pretrained_model folder below it"):
        build_encoder(backend, tmp_path / "empty")


def truncate(name: str) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        file = next(folder.glob(name))
        file.write_bytes(file.read_bytes()[:100])

    return edit


def remove(name: str) -> Callable[[Path], None]:
    return lambda folder: next(folder.glob(name)).unlink()


def write(name: str, text: str) -> Callable[[Path], None]:
    return lambda folder: (folder / name).write_text(text)


BROKEN = {
    "truncated weights": (truncate("model.safetensors"), "model.safetensors .* truncated"),
    "truncated statistics": (
        truncate("policy_preprocessor_step_*.safetensors"),
        "normalizer_processor.safetensors .* truncated",
    ),
    "missing statistics": (
        remove("policy_postprocessor_step_*.safetensors"),
        "has no policy_postprocessor_step_0_unnormalizer_processor.safetensors",
    ),
    "config not an object": (write("config.json", "[1, 2]"), "config.json holds a JSON list"),
    "config without type": (write("config.json", "{}"), "names no policy 'type'"),
    "processor not a pipeline": (
        write("policy_preprocessor.json", '{"name": "x"}'),
        "policy_preprocessor.json has no list of 'steps'",
    ),
}


@pytest.mark.parametrize("broken", list(BROKEN))
def test_broken_files_are_named_before_anything_loads(
    tiny: dict[str, Path], backend: str, broken: str, tmp_path: Path
) -> None:
    edit, message = BROKEN[broken]
    folder = copy_of(tiny, backend, tmp_path / "ckpt")
    edit(folder)
    with pytest.raises(FrtcUserError, match=message):
        build_encoder(backend, folder)
    with pytest.raises(FrtcUserError, match=message):
        build_policy(backend, folder, device="cpu")


def test_a_config_from_another_lerobot_version_is_named(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    folder = edit_config(copy_of(tiny, backend, tmp_path / "ckpt"), field_of_lerobot_0_9=1)
    with pytest.raises(
        FrtcUserError,
        match=r"not a valid LeRobot 0\.6\.1 config \(The fields `field_of_lerobot_0_9`",
    ):
        build_encoder(backend, folder)


@pytest.mark.parametrize(
    ("policy_type", "fix"),
    [("act", "frtc reads SmolVLA and pi0.5 checkpoints only"), ("pi0", "only"), ("other", "")],
)
def test_another_policy_type_says_what_frtc_reads(
    tiny: dict[str, Path], tmp_path: Path, policy_type: str, fix: str
) -> None:
    folder = edit_config(copy_of(tiny, "smolvla", tmp_path / "ckpt"), type=policy_type)
    with pytest.raises(FrtcUserError, match=f"holds a '{policy_type}' policy.*{fix}"):
        build_encoder("smolvla", folder)
    with pytest.raises(FrtcUserError, match="use the pi05 backend"):
        build_encoder("smolvla", tiny["pi05"])


def test_a_device_this_machine_lacks_is_refused(tiny: dict[str, Path], backend: str) -> None:
    with pytest.raises(FrtcUserError, match="device 'gpu' is not a torch device"):
        build_policy(backend, tiny[backend], device="gpu")
    if not torch.cuda.is_available():
        with pytest.raises(FrtcUserError, match="CUDA is not available here: use cpu"):
            build_encoder(backend, tiny[backend], device="cuda")


def test_dtype_aliases_and_torch_dtypes_are_taken(tiny: dict[str, Path], backend: str) -> None:
    for dtype in ("bf16", torch.bfloat16):
        identity = build_encoder(backend, tiny[backend], dtype=dtype).identity()
        assert identity.config["dtype"] == "bfloat16"
    with pytest.raises(FrtcUserError, match="unsupported dtype 'float16'"):
        build_policy(backend, tiny[backend], device="cpu", dtype="float16")


def test_an_action_wider_than_max_action_dim_is_refused(backend: str, tmp_path: Path) -> None:
    folder = BUILDERS[backend](tmp_path / "wide", state_dim=6, action_dim=10)
    with pytest.raises(FrtcUserError, match="10 action values but max_action_dim is 8"):
        build_policy(backend, folder, device="cpu")


def test_a_smolvla_state_wider_than_max_state_dim_is_refused(tmp_path: Path) -> None:
    folder = build_tiny_smolvla(tmp_path / "wide", state_dim=12)
    with pytest.raises(FrtcUserError, match="12 state values but max_state_dim is 8"):
        build_policy("smolvla", folder, device="cpu")


def test_a_pi05_state_wider_than_max_state_dim_runs(tmp_path: Path) -> None:
    """pi0.5 writes the state into its prompt, so LeRobot runs any width: so does frtc."""
    policy = build_policy("pi05", build_tiny_pi05(tmp_path / "wide", state_dim=12), device="cpu")
    latents = policy.encode(dict.fromkeys(policy.cameras, FRAMES))
    noise = torch.randn(2, policy.chunk_size, policy.policy_action_dim)
    assert policy.sample(latents, torch.randn(2, 12), noise).shape == (2, policy.chunk_size, 5)


def test_a_config_without_state_or_action_features_is_refused(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    folder = copy_of(tiny, backend, tmp_path / "ckpt")
    config = json.loads((folder / "config.json").read_text())
    del config["output_features"]["action"]
    edit_config(folder, output_features=config["output_features"])
    with pytest.raises(FrtcUserError, match="declares no 'action' in output_features"):
        build_policy(backend, folder, device="cpu")


def test_statistics_of_another_width_than_the_config_are_refused(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    """lerobot-train takes the action feature from the dataset its statistics come from, so
    another width means another training. (A state of another width is a fine-tune that kept
    its base model's input features: tests/frtc_train/policies/test_lerobot_train_checkpoints.)"""
    folder = copy_of(tiny, backend, tmp_path / "ckpt")
    config = json.loads((folder / "config.json").read_text())
    config["output_features"]["action"]["shape"] = [4]
    edit_config(folder, output_features=config["output_features"])
    with pytest.raises(FrtcUserError, match=r"statistics of 'action' have 5 values"):
        build_policy(backend, folder, device="cpu")


def test_tensors_of_another_shape_than_the_config_are_refused(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    folder = edit_config(copy_of(tiny, backend, tmp_path / "ckpt"), max_action_dim=16)
    with pytest.raises(FrtcUserError, match=r"does not match its .*config.*size mismatch"):
        build_policy(backend, folder, device="cpu")


def test_a_vlm_folder_without_a_tokenizer_is_named(tiny: dict[str, Path], tmp_path: Path) -> None:
    vlm = tmp_path / "vlm"
    vlm.mkdir()
    shutil.copy(tiny["smolvla"] / "vlm" / "config.json", vlm)
    with pytest.raises(FrtcUserError, match=f"VLM folder '{vlm}' holds no tokenizer"):
        build_encoder("smolvla", tiny["smolvla"], vlm=vlm)


def hub_named_tokenizer(folder: Path, name: str) -> Path:
    """Rewrite the preprocessor's prompt tokenizer to ``name``."""
    file = folder / "policy_preprocessor.json"
    pipeline = json.loads(file.read_text())
    for step in pipeline["steps"]:
        if step["registry_name"] == "tokenizer_processor":
            step["config"]["tokenizer_name"] = name
    file.write_text(json.dumps(pipeline))
    return folder


def test_a_moved_pi05_checkpoint_finds_its_bundled_tokenizer(
    tiny: dict[str, Path], tmp_path: Path
) -> None:
    original = tmp_path / "original"
    hub_named_tokenizer(copy_of(tiny, "pi05", original), str(original / "tokenizer"))
    moved = tmp_path / "moved"
    shutil.move(original, moved)
    policy = build_policy("pi05", moved, device="cpu", task="stack")
    reference = build_policy("pi05", tiny["pi05"], device="cpu", task="stack")
    latents = reference.encode(dict.fromkeys(reference.cameras, FRAMES))
    state, noise = torch.randn(2, 6), torch.randn(2, policy.chunk_size, policy.policy_action_dim)
    torch.testing.assert_close(
        policy.sample(latents, state, noise), reference.sample(latents, state, noise)
    )


def test_a_missing_pi05_tokenizer_says_to_pass_one(tiny: dict[str, Path], tmp_path: Path) -> None:
    folder = copy_of(tiny, "pi05", tmp_path / "ckpt")
    shutil.rmtree(folder / "tokenizer")
    hub_named_tokenizer(folder, "google/paligemma-3b-pt-224")
    with pytest.raises(FrtcUserError, match=r"prompt tokenizer .* offline .*pass tokenizer=DIR"):
        build_policy("pi05", folder, device="cpu")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FrtcUserError, match="holds no tokenizer"):
        build_policy("pi05", folder, device="cpu", tokenizer=empty)
    torch.testing.assert_close(encoded("pi05", folder), encoded("pi05", tiny["pi05"]))


def test_a_camera_the_checkpoint_lacks_says_how_to_cache_the_others(
    tiny: dict[str, Path], backend: str
) -> None:
    encoder = build_encoder(backend, tiny[backend])
    with pytest.raises(FrtcUserError, match=r"--cameras observation.images.front observation"):
        encoder.encode(FRAMES, "observation.images.side")


def test_cache_latents_with_a_broken_checkpoint_writes_nothing(
    tiny: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from tests.fixtures.dataset_factory import make_lerobot_dataset

    dataset = make_lerobot_dataset(tmp_path / "ds", episode_lengths=(3,), state_dim=6)
    folder = copy_of(tiny, "smolvla", tmp_path / "ckpt")
    truncate("model.safetensors")(folder)
    out = tmp_path / "cache"
    argv = ["cache-latents", str(dataset), "--encoder", "smolvla", "--checkpoint", str(folder)]
    assert frtc_data([*argv, "--output", str(out), "--device", "cpu", "--no-progress"]) == 2
    assert "model.safetensors (the policy's weights) is not a readable" in capsys.readouterr().err
    assert not out.exists()
