"""Checkpoints as ``lerobot-train`` writes them for users' robots, for both LeRobot backends.

``outputs/train/NAME/checkpoints/005000/{pretrained_model,training_state}`` with a ``last`` link,
fine-tunes whose config.json keeps the base model's input features, ``--peft`` adapters and
folders saved before LeRobot had processor files: frtc reads each as LeRobot's own policy and
processors do, or refuses it in one line that says what to do.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.encoders.lerobot_checkpoint import lerobot_policy_type, resolve_checkpoint_dir
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla
from tests.fixtures.lerobot_inputs import lerobot_batch, lerobot_reference, make_inputs
from tests.fixtures.tiny_vla_folders import BUILDERS

STATE = "observation.state"


def training_run(tiny: dict[str, Path], backend: str, run: Path) -> Path:
    """``run`` laid out as lerobot-train leaves it: two steps, ``last`` linking the newest."""
    for step in ("002500", "005000"):
        shutil.copytree(tiny[backend], run / "checkpoints" / step / "pretrained_model")
        (run / "checkpoints" / step / "pretrained_model" / "train_config.json").write_text("{}")
        state = run / "checkpoints" / step / "training_state"
        state.mkdir()
        (state / "training_step.json").write_text('{"step": 5000}')
    (run / "checkpoints" / "last").symlink_to("005000")
    return run


@pytest.mark.parametrize(
    "given",
    ["checkpoints/005000/pretrained_model/train_config.json", "checkpoints/005000/training_state"],
)
def test_a_file_or_the_training_state_of_a_step_names_its_pretrained_model(
    tiny: dict[str, Path], backend: str, tmp_path: Path, given: str
) -> None:
    """Any file beside config.json, and the optimizer state beside pretrained_model, name that
    checkpoint (frtc said an existing train_config.json "does not exist")."""
    run = training_run(tiny, backend, tmp_path / "outputs" / "train" / "so101")
    expected = run / "checkpoints" / "005000" / "pretrained_model"
    assert resolve_checkpoint_dir(run / given, backend) == expected
    assert lerobot_policy_type(run / given) == backend


def test_a_file_outside_a_checkpoint_is_named_as_a_file(backend: str, tmp_path: Path) -> None:
    stray = tmp_path / "notes.txt"
    stray.write_text("x")
    with pytest.raises(FrtcUserError, match=r"notes\.txt' is a file, not a LeRobot pretrained"):
        resolve_checkpoint_dir(stray, backend)


def base_model_state_width(folder: Path, width: int) -> Path:
    """config.json (and the normaliser's feature list) declare a ``width``-D state, as a
    ``lerobot-train --policy.path=lerobot/smolvla_base`` fine-tune keeps the base's features."""
    config = json.loads((folder / "config.json").read_text())
    config["input_features"][STATE]["shape"] = [width]
    (folder / "config.json").write_text(json.dumps(config))
    pre = json.loads((folder / "policy_preprocessor.json").read_text())
    for step in pre["steps"]:
        if step["registry_name"] == "normalizer_processor":
            step["config"]["features"][STATE]["shape"] = [width]
    (folder / "policy_preprocessor.json").write_text(json.dumps(pre))
    return folder


def test_a_fine_tune_keeping_its_base_models_state_width_runs_as_lerobot(
    backend: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Trained on a 7-D state, saved with the base model's 6-D one: LeRobot pads what it gets,
    so it runs the 7-D state its statistics normalise (and fails on a 6-D one); frtc refused
    the checkpoint ("the processor and the config come from different trainings")."""
    folder = base_model_state_width(BUILDERS[backend](tmp_path / "ft", state_dim=7), 6)
    policy = build_policy(backend, folder, device="cpu", task="stack")
    assert policy.state_dim == 7
    assert "declares a 6-D state" in capsys.readouterr().err
    frames, state, noise = make_inputs(policy, 5)
    assert state.shape == (2, 7)
    reference_policy, pre, post = lerobot_reference(backend, folder)
    batch = pre(lerobot_batch(frames, state, "stack"))
    reference = post(reference_policy.predict_action_chunk(batch, noise=noise))
    chunk = policy.sample(policy.encode(frames), state, noise)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)


def test_a_smolvla_fine_tune_whose_statistics_exceed_max_state_dim_is_refused(
    tmp_path: Path,
) -> None:
    folder = base_model_state_width(build_tiny_smolvla(tmp_path / "ft", state_dim=12), 6)
    with pytest.raises(FrtcUserError, match="12 state values but max_state_dim is 8"):
        build_policy("smolvla", folder, device="cpu")


def test_a_peft_adapter_folder_says_to_merge_it(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    """``lerobot-train --peft`` saves adapter_model.safetensors instead of model.safetensors."""
    folder = shutil.copytree(tiny[backend], tmp_path / "pretrained_model")
    (folder / "model.safetensors").rename(folder / "adapter_model.safetensors")
    (folder / "adapter_config.json").write_text('{"peft_type": "LORA", "r": 8}')
    for build in (build_policy, build_encoder):
        with pytest.raises(FrtcUserError, match=r"holds a PEFT adapter .*merge_and_unload") as err:
            build(backend, folder, device="cpu")
        assert "\n" not in str(err.value)


def test_a_checkpoint_from_before_processor_files_says_how_to_migrate(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    folder = shutil.copytree(tiny[backend], tmp_path / "pretrained_model")
    for file in folder.glob("policy_*"):
        file.unlink()
    with pytest.raises(FrtcUserError, match=r"older than 0\.4 .*migrate_policy_normalization"):
        build_encoder(backend, folder, device="cpu")


def test_the_cameras_of_a_training_run_folder_encode_as_its_last_checkpoint(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    run = training_run(tiny, backend, tmp_path / "outputs" / "train" / "so101")
    frames = torch.randint(0, 256, (2, 24, 40, 3), dtype=torch.uint8)
    latents = [
        build_encoder(backend, folder).encode(frames, DEFAULT_CAMERAS[0])
        for folder in (run, run / "checkpoints" / "last", tiny[backend])
    ]
    torch.testing.assert_close(latents[0], latents[2], rtol=0, atol=0)
    torch.testing.assert_close(latents[1], latents[2], rtol=0, atol=0)


def test_a_pi05_trained_with_compile_model_leaves_matmul_precision_alone(
    tiny: dict[str, Path], tmp_path: Path
) -> None:
    """LeRobot's pi0.5 sets torch's float32 matmul precision to "high" (TF32 on GPUs) for the
    whole process when its config has compile_model=true; frtc never runs the compiled code."""
    folder = shutil.copytree(tiny["pi05"], tmp_path / "pretrained_model")
    config = json.loads((folder / "config.json").read_text())
    config.update(compile_model=True, gradient_checkpointing=True)
    (folder / "config.json").write_text(json.dumps(config))
    before = torch.get_float32_matmul_precision()
    try:
        policy = build_policy("pi05", folder, device="cpu", task="stack")
        assert torch.get_float32_matmul_precision() == before
    finally:
        torch.set_float32_matmul_precision(before)
    plain = build_policy("pi05", tiny["pi05"], device="cpu", task="stack")
    frames, state, noise = make_inputs(policy, 2)
    torch.testing.assert_close(
        policy.sample(policy.encode(frames), state, noise),
        plain.sample(plain.encode(frames), state, noise),
        rtol=0,
        atol=0,
    )


def test_a_setting_lerobot_does_not_run_is_one_line(tiny: dict[str, Path], tmp_path: Path) -> None:
    """SmolVLA's config raises NotImplementedError for ``use_delta_joint_actions_aloha``; frtc
    let it through as a traceback."""
    folder = shutil.copytree(tiny["smolvla"], tmp_path / "pretrained_model")
    config = json.loads((folder / "config.json").read_text())
    config["use_delta_joint_actions_aloha"] = True
    (folder / "config.json").write_text(json.dumps(config))
    for build in (build_policy, build_encoder):
        with pytest.raises(FrtcUserError, match=r"LeRobot 0\.6\.1 cannot run this checkpoint"):
            build("smolvla", folder, device="cpu")
