"""The LeRobot VLA backends (``smolvla``, ``pi05``) on checkpoints and inputs as users bring them.

Each test copies a tiny random checkpoint (``frtc_train.testing.tiny_vla``) and changes it the
way a user's folder differs (another normalisation mode, statistics left out, ``use_cache``
off), or calls the backend with inputs of the wrong shape. frtc either runs it as LeRobot's own
``predict_action_chunk`` does, or refuses it with one :class:`FrtcUserError` naming the problem,
never a traceback from deep inside LeRobot (or, worse, a silently wrong chunk).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import build_tiny_smolvla
from tests.fixtures.lerobot_inputs import lerobot_batch, lerobot_reference, make_inputs

PROCESSORS = ("policy_preprocessor.json", "policy_postprocessor.json")


@pytest.fixture(scope="module")
def policies(tiny: dict[str, Path]) -> dict[str, Any]:
    return {name: build_policy(name, folder, device="cpu") for name, folder in tiny.items()}


def edit_json(file: Path, change: Callable[[dict[str, Any]], None]) -> None:
    data = json.loads(file.read_text())
    change(data)
    file.write_text(json.dumps(data))


def with_normalisation(folder: Path, mode: str) -> Path:
    """The checkpoint trained with ``mode`` for the state and the action (config + processors)."""

    def config(data: dict[str, Any]) -> None:
        data["normalization_mapping"].update(STATE=mode, ACTION=mode)

    def processor(data: dict[str, Any]) -> None:
        for step in data["steps"]:
            if "norm_map" in step.get("config", {}):
                step["config"]["norm_map"].update(STATE=mode, ACTION=mode)

    edit_json(folder / "config.json", config)
    for name in PROCESSORS:
        edit_json(folder / name, processor)
    return folder


def without_statistics(folder: Path) -> Path:
    """The processors saved with no dataset statistics (no normaliser state files)."""

    def drop(data: dict[str, Any]) -> None:
        for step in data["steps"]:
            state_file = step.pop("state_file", None)
            if state_file:
                (folder / state_file).unlink()

    for name in PROCESSORS:
        edit_json(folder / name, drop)
    return folder


def lerobot_chunk(backend: str, folder: Path, frames: dict, state: torch.Tensor, noise: Any) -> Any:
    """LeRobot's own path on ``folder``: from_pretrained + processors + predict_action_chunk."""
    policy, pre, post = lerobot_reference(backend, folder)
    batch = pre(lerobot_batch(frames, state, "stack the cups"))
    return post(policy.predict_action_chunk(batch, noise=noise))


def test_a_mode_without_its_statistics_is_refused_at_load(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    """QUANTILE10 reads q10/q90, which the dataset's statistics lack: LeRobot raised a bare
    ValueError only at the first sample (after caching, mid-training)."""
    folder = with_normalisation(shutil.copytree(tiny[backend], tmp_path / "ckpt"), "QUANTILE10")
    with pytest.raises(FrtcUserError, match=r"QUANTILE10, which needs the 'q10' and 'q90'") as err:
        build_policy(backend, folder, device="cpu")
    assert "\n" not in str(err.value) and "policy_preprocessor.json" in str(err.value)


def test_processors_saved_without_statistics_are_refused_at_load(
    tiny: dict[str, Path], backend: str, tmp_path: Path
) -> None:
    """With no statistics LeRobot passes raw state and actions to a policy trained on
    normalised ones, without a word."""
    folder = without_statistics(shutil.copytree(tiny[backend], tmp_path / "ckpt"))
    with pytest.raises(FrtcUserError, match=r"statistics of 'observation\.state' are: none"):
        build_policy(backend, folder, device="cpu")


@pytest.mark.parametrize("mode", ["IDENTITY", "MIN_MAX"])
def test_other_normalisation_modes_sample_as_lerobot_does(
    tiny: dict[str, Path], backend: str, mode: str, tmp_path: Path
) -> None:
    folder = with_normalisation(shutil.copytree(tiny[backend], tmp_path / "ckpt"), mode)
    if mode == "IDENTITY":
        without_statistics(folder)  # IDENTITY reads none
    policy = build_policy(backend, folder, device="cpu", task="stack the cups")
    frames, state, noise = make_inputs(policy, 4)
    reference = lerobot_chunk(backend, folder, frames, state, noise)
    chunk = policy.sample(policy.encode(frames), state, noise)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)


def test_smolvla_with_use_cache_off_samples_as_with_it(
    tiny: dict[str, Path], tmp_path: Path
) -> None:
    """LeRobot 0.6.1 cannot sample a ``use_cache: false`` SmolVLA (its expert gets no prefix:
    AttributeError); the cached prefix is the same computation, so frtc uses it."""
    folder = shutil.copytree(tiny["smolvla"], tmp_path / "ckpt")
    edit_json(folder / "config.json", lambda data: data.update(use_cache=False))
    policy = build_policy("smolvla", folder, device="cpu", task="stack the cups")
    frames, state, noise = make_inputs(policy, 5)
    reference = lerobot_chunk("smolvla", tiny["smolvla"], frames, state, noise)
    torch.testing.assert_close(
        policy.sample(policy.encode(frames), state, noise), reference, rtol=1e-5, atol=1e-5
    )
    latents = policy.encode(frames)
    v = policy.velocity(noise, torch.full((2,), 0.5), latents, state)
    assert v.shape == noise.shape and torch.isfinite(v).all()


def _malformed(policy: Any) -> list[tuple[str, Callable[[], Any]]]:
    frames, state, noise = make_inputs(policy, 6)
    z = policy.encode(frames)
    tau = torch.full((2,), 0.5)

    def latents(change: Callable[[torch.Tensor], torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: change(v) for k, v in z.items()}

    return [
        ("latent of camera", lambda: policy.sample(latents(lambda v: v[:, :5]), state, noise)),
        ("latent of camera", lambda: policy.sample(latents(lambda v: v[..., :16]), state, noise)),
        ("latent of camera", lambda: policy.velocity(noise, tau, latents(lambda v: v[:1]), state)),
        ("noise must be", lambda: policy.sample(z, state, noise[..., : policy.action_dim])),
        ("noise must be", lambda: policy.sample(z, state, noise[:, :6])),
        ("x_tau must be", lambda: policy.velocity(noise[:1], tau[:1], z, state)),
        ("tau must be", lambda: policy.velocity(noise, torch.full((3,), 0.5), z, state)),
        ("not a string", lambda: policy.sample(z, state, noise, task=[None, "stack"])),
    ]


def test_malformed_inputs_are_named_in_one_line(policies: dict[str, Any], backend: str) -> None:
    """Latents of another grid, width or batch than the state's (fewer tokens ran silently),
    noise / x_tau / tau of another shape and a task that is not a string."""
    for message, call in _malformed(policies[backend]):
        with pytest.raises(FrtcUserError, match=message):
            call()


@pytest.mark.parametrize("steps", [0, -2, 2.5])
def test_euler_steps_below_one_are_refused(
    policies: dict[str, Any], backend: str, steps: float
) -> None:
    """With 0 or fewer steps LeRobot's Euler loop never ran and the noise came back, unnormalised,
    as the chunk (``sample(steps=-2)``, ``FutureRTCRuntime(steps=-2)``); 0 meant the default."""
    from frtc_train.policies.base import euler_steps

    policy = policies[backend]
    frames, state, noise = make_inputs(policy, 7)
    with pytest.raises(FrtcUserError, match="Euler steps must be"):
        policy.sample(policy.encode(frames), state, noise, steps)
    with pytest.raises(FrtcUserError, match="Euler steps must be"):
        euler_steps(policy, steps)  # type: ignore[arg-type]
    assert euler_steps(policy) == policy.num_steps == 4
    assert euler_steps(policy, 2) == 2


def test_a_config_value_lerobot_cannot_decode_is_named_readably(tmp_path: Path) -> None:
    """draccus prints its decoding errors with a dot between letters ("V.a.l.u.e"); the
    refusal names the field and the message as written."""
    folder = build_tiny_smolvla(tmp_path / "ckpt")
    config = json.loads((folder / "config.json").read_text())
    config["resize_imgs_with_padding"] = None
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(FrtcUserError) as err:
        build_policy("smolvla", folder, device="cpu")
    message = str(err.value)
    assert "resize_imgs_with_padding: Value must not be None" in message
    assert "V.a.l" not in message
