"""An output folder that holds an earlier validation: an error while the videos are encoded (the
slow part of writing, where a Ctrl-C lands) leaves its files as they were.

Before: each video was encoded in place, so the earlier run's ``videos/state_0_d1.mp4`` was
already this run's when the next one failed, next to the earlier ``results.json`` that listed
it as its own.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from frtc_train.simeval.report import VIDEO_STAGING, write_outputs
from frtc_train.simeval.validation import ValidationSettings, run_validation
from frtc_train.simeval.videos import Clips
from tests.fixtures.validation_factory import FRAME, write_models


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Clips]:
    """The results and the clips of a short validation with two videos."""
    policy, adapter = write_models(tmp_path_factory.mktemp("models"))
    settings = ValidationSettings(
        policy_backend="demo", policy_dir=str(policy), adapter_dir=str(adapter),
        modes=["stale"], delays=[1], episodes=2, execute=4, max_seconds=0.3, image_size=FRAME,
        videos=2, video_modes=["stale"], measure_errors=False,
    )  # fmt: skip
    clips: Clips = {}
    return run_validation(settings, clips=clips), clips


def test_a_failed_video_leaves_the_earlier_outputs_as_they_were(
    run: tuple[dict[str, Any], Clips], tmp_path: Path
) -> None:
    results, clips = run
    out = tmp_path / "out"
    write_outputs(copy.deepcopy(results), out, clips)
    earlier = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert Path("videos/state_0_d1.mp4") in earlier
    changed = {("stale", 1, 0): [255 - f for f in clips[("stale", 1, 0)]], ("stale", 1, 1): []}
    with pytest.raises(IndexError):  # the second video has no frame to encode
        write_outputs(copy.deepcopy(results), out, changed)
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == earlier
    assert not (out / VIDEO_STAGING).exists()
    written = write_outputs(copy.deepcopy(results), out, clips)  # and a whole run still writes
    assert json.loads(written["json"].read_text())["videos"] == [
        "videos/state_0_d1.mp4", "videos/state_1_d1.mp4",
    ]  # fmt: skip
