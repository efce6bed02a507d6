"""LeRobot 0.6.1 checkpoints saved with non-default configs, against LeRobot's own forward.

Each test copies a tiny SmolVLA or pi0.5 (``frtc_train.testing.tiny_vla``) and changes a config
field the way ``lerobot-train --policy.FIELD=...`` would have saved it; frtc's latents and chunks
must equal LeRobot's ``predict_action_chunk`` on the same batch, or the checkpoint is refused in
one line when LeRobot cannot run it either.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from frtc_data.encoders.base import build_encoder
from frtc_data.errors import FrtcUserError
from frtc_train.policies.base import build_policy
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_pi05, build_tiny_smolvla
from tests.fixtures.lerobot_inputs import lerobot_batch, lerobot_reference, make_inputs


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_tiny_smolvla(tmp_path_factory.mktemp("smolvla") / "pretrained_model")


def resized(tiny: Path, folder: Path, size: list[int]) -> Path:
    """``tiny`` saved with ``resize_imgs_with_padding = size`` (w, h); weights unchanged."""
    shutil.copytree(tiny, folder)
    config = json.loads((folder / "config.json").read_text())
    config["resize_imgs_with_padding"] = size
    (folder / "config.json").write_text(json.dumps(config))
    return folder


@pytest.mark.parametrize("side", [16, 64])  # the tiny VLM's own image_size is 32
def test_smolvla_resized_to_another_size_than_its_vlm_runs_as_lerobot(
    tiny: Path, tmp_path: Path, side: int
) -> None:
    """LeRobot feeds SmolVLM images at ``resize_imgs_with_padding``, not at the VLM's
    ``image_size``: the latent grid follows that size (frtc used to expect the VLM's grid and
    refused its own latents)."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    folder = resized(tiny, tmp_path / "resized", [side, side])
    backend = build_policy("smolvla", folder, device="cpu", task="stack")
    grid = side // 4 // 2  # 4-pixel patches, pixel shuffle by 2
    assert backend.encoder.grid == (grid, grid)
    policy = SmolVLAPolicy.from_pretrained(folder)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    seen: list[torch.Tensor] = []
    connector = policy.model.vlm_with_expert.get_vlm_model().connector
    hook = connector.register_forward_hook(lambda _m, _i, out: seen.append(out.detach().clone()))
    frames, state, noise = make_inputs(backend, 3)
    try:
        batch = pre(lerobot_batch(frames, state, "stack"))
        reference = post(policy.predict_action_chunk(batch, noise=noise))
    finally:
        hook.remove()
    latents = backend.encode(frames)
    for camera, internal in zip(backend.cameras, seen, strict=True):
        assert latents[camera].shape == (2, grid * grid, backend.encoder.dim)
        torch.testing.assert_close(latents[camera], internal, rtol=0, atol=0)
    chunk = backend.sample(latents, state, noise)
    torch.testing.assert_close(chunk, reference, rtol=1e-5, atol=1e-5)
    encoder = build_encoder("smolvla", folder)
    assert encoder.grid == (grid, grid)
    assert encoder.identity().config["grid"] == [grid, grid]


@pytest.mark.parametrize("size", [[32, 16], [20, 20]])
def test_a_resize_smolvlms_connector_cannot_take_is_one_line(
    tiny: Path, tmp_path: Path, size: list[int]
) -> None:
    """A non-square patch grid, or one the pixel shuffle does not divide, fails inside LeRobot
    with a reshape error; frtc names the config field."""
    folder = resized(tiny, tmp_path / "bad", size)
    with pytest.raises(FrtcUserError, match=r"resize_imgs_with_padding .* needs a square grid"):
        build_encoder("smolvla", folder)


def with_visual_mode(folder: Path, mode: str) -> Path:
    """``folder`` trained with its camera images normalised by ``mode`` (config + processors)."""
    config = json.loads((folder / "config.json").read_text())
    config["normalization_mapping"]["VISUAL"] = mode
    (folder / "config.json").write_text(json.dumps(config))
    for name in ("policy_preprocessor.json", "policy_postprocessor.json"):
        pipeline = json.loads((folder / name).read_text())
        for step in pipeline["steps"]:
            if "norm_map" in step.get("config", {}):
                step["config"]["norm_map"]["VISUAL"] = mode
        (folder / name).write_text(json.dumps(pipeline))
    return folder


@pytest.mark.parametrize("kind", ["smolvla", "pi05"])
@pytest.mark.parametrize("mode", ["MEAN_STD", "MIN_MAX"])
def test_a_checkpoint_that_normalises_its_images_encodes_as_lerobot(
    tmp_path: Path, kind: str, mode: str
) -> None:
    """LeRobot's preprocessor normalises camera images with the dataset's image statistics
    when the checkpoint's VISUAL mode is not IDENTITY; frtc's latents used to skip that step
    (chunks off by ~0.1 with no error)."""
    build = build_tiny_pi05 if kind == "pi05" else build_tiny_smolvla
    folder = build(tmp_path / kind, dataset_cameras=DEFAULT_CAMERAS)  # image statistics too
    with_visual_mode(folder, mode)
    backend = build_policy(kind, folder, device="cpu", task="stack")
    policy, pre, post = lerobot_reference(kind, folder)
    frames, state, noise = make_inputs(backend, 4)
    reference = post(
        policy.predict_action_chunk(pre(lerobot_batch(frames, state, "stack")), noise=noise)
    )
    torch.testing.assert_close(
        backend.sample(backend.encode(frames), state, noise), reference, rtol=1e-5, atol=1e-5
    )
    encoder = build_encoder(kind, folder)  # cache-latents: the same latents, another identity
    camera = backend.cameras[0]
    torch.testing.assert_close(
        encoder.encode(frames[camera], camera), backend.encode(frames)[camera]
    )
    assert encoder.identity().config["image_normalization"] == mode
    plain = build_encoder(kind, build(tmp_path / "plain", dataset_cameras=DEFAULT_CAMERAS))
    assert "image_normalization" not in plain.identity().config


def test_a_pi05_with_a_non_square_image_resolution_is_one_line(tmp_path: Path) -> None:
    """LeRobot's pi0.5 raises a bare ValueError while building such a policy."""
    folder = build_tiny_pi05(tmp_path / "pi05")
    config = json.loads((folder / "config.json").read_text())
    config["image_resolution"] = [32, 48]
    (folder / "config.json").write_text(json.dumps(config))
    for build in (build_encoder, build_policy):
        with pytest.raises(FrtcUserError, match=r"image_resolution \[32, 48\].*square images"):
            build("pi05", folder)
