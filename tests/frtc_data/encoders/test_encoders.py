"""The `pixels` and `demo` frozen encoders: exact definitions, checkpoints, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from frtc_data.encoders.base import build_encoder
from frtc_data.encoders.demo import (
    DemoEncoder,
    DemoEncoderConfig,
    DemoEncoderNet,
    load_demo_encoder,
    save_demo_encoder,
)
from frtc_data.encoders.pixels import PixelsEncoder
from frtc_data.errors import FrtcUserError

CAM = "observation.images.front"


def _frames(b: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, h, w, 3), dtype=torch.uint8, generator=gen)


def test_pixels_matches_the_written_definition() -> None:
    # 64x48 input, grid 6x8 (gh x gw), patch 2: area resize to 12x16 = mean of 4x4 blocks
    frames = _frames(2, 48, 64)
    encoder = PixelsEncoder(grid=(6, 8), patch=2)
    latents = encoder.encode(frames, CAM)
    assert latents.shape == (2, 48, 12) and latents.dtype == torch.float32
    x = frames.numpy().astype(np.float64) / 255.0
    small = x.reshape(2, 12, 4, 16, 4, 3).mean(axis=(2, 4))  # [B, 12, 16, 3]
    for gy, gx, py, px, c in [(0, 0, 0, 0, 0), (2, 5, 1, 0, 2), (5, 7, 1, 1, 1), (3, 1, 0, 1, 0)]:
        token = gy * 8 + gx
        element = (py * 2 + px) * 3 + c
        expected = small[:, gy * 2 + py, gx * 2 + px, c]
        np.testing.assert_allclose(latents[:, token, element].numpy(), expected, atol=1e-6)
    assert float(latents.min()) >= 0.0 and float(latents.max()) <= 1.0


def test_pixels_defaults_and_registry() -> None:
    encoder = build_encoder("pixels")
    assert encoder.grid == (8, 8) and encoder.dim == 48
    assert encoder.encode(_frames(3, 30, 50), CAM).shape == (3, 64, 48)
    identity = encoder.identity()
    assert identity.name == "pixels" and identity.config == {"grid": [8, 8], "patch": 4}
    assert build_encoder("pixels", grid=[2, 3], patch=1).encode(_frames(1, 8, 8), CAM).shape == (
        1,
        6,
        3,
    )


def test_pixels_rejects_bad_use(tmp_path) -> None:
    with pytest.raises(FrtcUserError, match="no weights"):
        build_encoder("pixels", tmp_path)
    with pytest.raises(FrtcUserError, match="unknown option"):
        build_encoder("pixels", size=3)
    with pytest.raises(FrtcUserError, match=r"uint8 \[B, H, W, 3\]"):
        PixelsEncoder().encode(torch.zeros(1, 3, 8, 8), CAM)
    with pytest.raises(FrtcUserError, match="did you mean 'pixels'"):
        build_encoder("pixel")


def _net(
    seed: int = 0, cameras: tuple[str, ...] = (CAM, "observation.images.wrist")
) -> DemoEncoderNet:
    torch.manual_seed(seed)
    return DemoEncoderNet(DemoEncoderConfig(cameras=list(cameras), widths=[8, 16, 16], dim=24))


def test_demo_encoder_shapes_and_batch_independence() -> None:
    net = _net()
    encoder = DemoEncoder(net)
    frames = _frames(4, 96, 96)
    latents = encoder.encode(frames, CAM)
    assert latents.shape == (4, 64, 24)
    # other frame sizes are resized inside; cameras have their own weights
    assert encoder.encode(_frames(2, 48, 64), CAM).shape == (2, 64, 24)
    wrist = encoder.encode(frames, "observation.images.wrist")
    assert not torch.allclose(wrist, latents)
    # a frame's latent does not depend on the rest of its batch (cache batching is free)
    single = torch.cat([encoder.encode(frames[i : i + 1], CAM) for i in range(4)])
    torch.testing.assert_close(single, latents, atol=1e-5, rtol=1e-5)
    with pytest.raises(FrtcUserError, match="no net for camera 'side'"):
        encoder.encode(frames, "side")


@pytest.mark.parametrize("size", [(96, 96), (48, 64), (37, 50)])
def test_demo_frozen_view_is_bit_identical_to_the_net(size: tuple[int, int]) -> None:
    # the latents of the frozen view (hence caches) must be exactly those of the trainable
    # net's own forward, resized inputs included
    frames = _frames(5, *size, seed=7)
    reference = _net(seed=2)
    with torch.inference_mode():
        expected = reference(frames, CAM)
    frozen = DemoEncoder(_net(seed=2))
    assert frozen.identity().weights_sha256 == reference.weights_sha256()
    with torch.inference_mode():
        got = frozen.encode(frames, CAM)
    assert got.dtype == torch.float32 and torch.equal(got, expected)


def test_demo_net_trains_but_frozen_view_does_not() -> None:
    net = _net()
    loss = net(_frames(2, 96, 96), CAM).square().mean()
    loss.backward()
    grads = [p.grad for p in net.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)
    frozen = DemoEncoder(_net())
    assert all(not p.requires_grad for p in frozen.net.parameters())
    assert not frozen.net.training


def test_demo_checkpoint_round_trip(tmp_path) -> None:
    net = _net(seed=3)
    save_demo_encoder(net, tmp_path / "enc")
    loaded = load_demo_encoder(tmp_path / "enc")
    frames = _frames(2, 96, 96)
    torch.testing.assert_close(loaded(frames, CAM), net(frames, CAM), atol=0, rtol=0)
    a = build_encoder("demo", tmp_path / "enc")
    assert a.identity().weights_sha256 == net.weights_sha256()
    assert a.identity().config["cameras"] == [CAM, "observation.images.wrist"]
    assert _net(seed=4).weights_sha256() != net.weights_sha256()


def test_demo_loads_from_a_policy_folder(tmp_path) -> None:
    # a demo policy folder: its own config keys and tensors next to the encoder's
    net = _net(seed=1)
    folder = tmp_path / "policy"
    folder.mkdir()
    tensors = {**net.prefixed_state_dict(), "flow.head.weight": torch.ones(3, 4)}
    save_file(tensors, str(folder / "model.safetensors"))
    config = {
        "kind": "frtc-demo-policy",
        "chunk_size": 16,
        "encoder": {"cameras": [CAM, "observation.images.wrist"], "widths": [8, 16, 16], "dim": 24},
    }
    (folder / "config.json").write_text(json.dumps(config))
    encoder = build_encoder("demo", folder)
    assert encoder.identity().weights_sha256 == net.weights_sha256()
    frames = _frames(1, 96, 96)
    torch.testing.assert_close(encoder.encode(frames, CAM), net(frames, CAM).detach())


def test_demo_refuses_wrong_checkpoints(tmp_path) -> None:
    with pytest.raises(FrtcUserError, match="needs --checkpoint"):
        build_encoder("demo")
    with pytest.raises(FrtcUserError, match="is not a demo encoder or demo policy checkpoint"):
        build_encoder("demo", tmp_path)
    save_demo_encoder(_net(), tmp_path / "enc")
    config = json.loads((tmp_path / "enc" / "config.json").read_text())
    config["encoder"]["dim"] = 32  # weights no longer match
    (tmp_path / "enc" / "config.json").write_text(json.dumps(config))
    with pytest.raises(FrtcUserError, match=r"does not match its config\.json"):
        build_encoder("demo", tmp_path / "enc")
    config["encoder"]["colour"] = 1
    (tmp_path / "enc" / "config.json").write_text(json.dumps(config))
    with pytest.raises(FrtcUserError, match="unknown key"):
        build_encoder("demo", tmp_path / "enc")
    (tmp_path / "enc" / "config.json").write_text(json.dumps({"kind": "something-else"}))
    with pytest.raises(FrtcUserError, match="no 'encoder' section"):
        build_encoder("demo", tmp_path / "enc")
    (tmp_path / "enc" / "model.safetensors").write_bytes(b"not safetensors")
    (tmp_path / "enc" / "config.json").write_text(json.dumps({"encoder": {"cameras": [CAM]}}))
    with pytest.raises(FrtcUserError, match="cannot be read"):
        build_encoder("demo", tmp_path / "enc")
