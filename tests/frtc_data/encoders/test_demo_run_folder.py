"""The demo encoder and policy load from a demo policy's run folder as from its export.

``frtc-train recipes/demo_policy.yaml`` writes ``RUN/model/``; ``validate`` and ``serve``
take ``RUN``, and ``cache-latents --checkpoint RUN`` refused it ("expected config.json").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_data.encoders.demo import build_demo
from frtc_data.errors import FrtcUserError
from frtc_train.policies.demo_policy.model import load_demo_policy_net, save_demo_policy
from tests.fixtures.validation_factory import tiny_policy_net


def test_a_run_folder_reads_its_model_export(tmp_path: Path) -> None:
    run = tmp_path / "demo_policy"
    save_demo_policy(tiny_policy_net(12), run / "model")
    (run / "checkpoints").mkdir()  # a run folder's other contents
    assert build_demo(run).identity() == build_demo(run / "model").identity()
    assert load_demo_policy_net(run).config == load_demo_policy_net(run / "model").config
    with pytest.raises(FrtcUserError, match="is not a demo encoder or demo policy checkpoint"):
        build_demo(tmp_path / "empty")
