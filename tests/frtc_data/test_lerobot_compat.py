"""frtc_data.lerobot_compat: the version guard and each LeRobot workaround in place."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest
from lerobot.configs import DepthEncoderConfig
from lerobot.datasets import dataset_writer

from frtc_data import lerobot_compat as compat


def test_the_pinned_lerobot_is_installed_and_passes_quietly():
    assert compat.installed_lerobot_version() == compat.LEROBOT_VERSION == "0.6.1"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert compat.check_lerobot_version() is True


def test_another_lerobot_version_warns_naming_both():
    with pytest.warns(compat.LeRobotVersionWarning, match=r"lerobot==0\.6\.1 but 0\.7\.0"):
        assert compat.check_lerobot_version("0.7.0") is False
    with pytest.warns(compat.LeRobotVersionWarning, match="unknown version"):
        compat.check_lerobot_version("")


def test_a_missing_internal_names_itself_and_the_fix():
    class Encoder:
        _frame_queues = 0

    compat.require(Encoder(), ("_frame_queues",), "StreamingVideoEncoder")
    with pytest.raises(compat.LeRobotInternalsError, match=r"no _threads .*lerobot==0\.6\.1"):
        compat.require(Encoder(), ("_frame_queues", "_threads"), "StreamingVideoEncoder")


def test_every_internal_the_encoder_relies_on_exists_in_this_lerobot(tmp_path):
    encoder = compat.BlockingStreamingEncoder(fps=10, queue_maxsize=2)
    assert all(hasattr(encoder, name) for name in compat.BlockingStreamingEncoder.INTERNALS)
    encoder.start_episode(["cam"], tmp_path)
    assert encoder.frames_fed == {"cam": 0}
    assert isinstance(encoder._threads["cam"], compat.CameraEncoderThread)
    encoder.cancel_episode()


def test_a_cancelled_episode_still_ends_the_video_stream(tmp_path, capfd):
    """SVT-AV1 prints "deinit called without sending EOS" when closed before the end of stream."""
    encoder = compat.BlockingStreamingEncoder(fps=10, queue_maxsize=2)
    assert encoder._rgb_encoder.vcodec == "libsvtav1"
    encoder.start_episode(["cam"], tmp_path)
    for _ in range(3):
        encoder.feed_frame("cam", np.zeros((64, 64, 3), np.uint8))
    deadline = time.monotonic() + 30
    while not encoder._frame_queues["cam"].empty() and time.monotonic() < deadline:
        time.sleep(0.01)
    encoder.cancel_episode()
    assert "without sending EOS" not in capfd.readouterr().err


def test_the_created_dataset_carries_the_corrected_encoder_and_writer(tmp_path):
    features = {
        "observation.images.cam": {
            "dtype": "video",
            "shape": (32, 32, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
    }
    dataset = compat.create_streaming_dataset(
        repo_id="frtc/compat",
        fps=10,
        features=features,
        root=tmp_path / "ds",
        robot_type="r",
        use_videos=True,
        encoder_queue_maxsize=4,
        video_backend="pyav",
    )
    try:
        assert type(dataset.writer) is compat.EmbeddingSkippingWriter
        assert isinstance(compat.streaming_encoder(dataset), compat.BlockingStreamingEncoder)
    finally:
        dataset.finalize()


def test_the_embedding_swap_is_undone_even_when_the_write_fails():
    original = dataset_writer.embed_images
    with pytest.raises(KeyError), compat._embedding_skipped():
        assert dataset_writer.embed_images is compat._unchanged
        raise KeyError("boom")
    assert dataset_writer.embed_images is original


def test_depth_settings_turn_off_b_frames_and_keep_the_user_s_choice():
    default = compat.depth_encoder_settings(None, quiet=True)
    params = default.extra_options["x265-params"].split(":")
    assert "bframes=0" in params and "log-level=error" in params
    mine = DepthEncoderConfig(extra_options={"x265-params": "bframes=2"})
    assert compat.depth_encoder_settings(mine, quiet=False).extra_options == {
        "x265-params": "bframes=2"
    }


@pytest.mark.integration  # imports LeRobot's pi0.5 (transformers): seconds
def test_the_tiny_pi05_hook_substitutes_lerobot_only_inside_its_block():
    from lerobot.policies.pi05 import modeling_pi05 as mod

    from frtc_data.testing.tiny_pi05 import pi05_construction

    def names() -> tuple:
        return (
            mod.get_gemma_config,
            mod.PaliGemmaForConditionalGenerationWithPiGemma,
            mod.PiGemmaForCausalLM,
        )

    lerobot_own = names()
    with pi05_construction(None):  # a real checkpoint: nothing substituted
        assert names() == lerobot_own
    with pytest.raises(KeyError), pi05_construction({"vocab_size": 16, "vision": {}}):
        assert all(a is not b for a, b in zip(names(), lerobot_own, strict=True))
        raise KeyError("a failed build")
    assert names() == lerobot_own
