"""``frtc-train serve`` loads the frozen policy with the options its adapter was trained with.

A real SmolVLA checkpoint names its VLM by hub id; offline, training needs
``policy.options.vlm=DIR``. The server reads the same options from the run's ``recipe.yaml``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from frtc_data.errors import FrtcUserError
from frtc_train.serving.setup import ServeSettings, build_runtime, policy_options
from frtc_train.testing.tiny_vla import DEFAULT_CAMERAS, build_tiny_smolvla, tiny_vla_adapter

HUB_VLM = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"


def hub_named_smolvla(root: Path) -> tuple[Path, Path]:
    """``(checkpoint naming its VLM by hub id, the VLM's local folder elsewhere)``."""
    checkpoint = build_tiny_smolvla(root / "pretrained_model")
    vlm = root / "local_vlm"
    shutil.move(checkpoint / "vlm", vlm)
    config = json.loads((checkpoint / "config.json").read_text())
    config["vlm_model_name"] = HUB_VLM
    (checkpoint / "config.json").write_text(json.dumps(config))
    return checkpoint, vlm


def training_run(root: Path, checkpoint: Path, options: dict[str, object]) -> Path:
    """A run folder as ``frtc-train`` leaves it: ``recipe.yaml`` and the exported ``model/``."""
    run = root / "run"
    tiny_vla_adapter().save_pretrained(run / "model")
    policy = {"backend": "smolvla", "checkpoint": str(checkpoint), "options": options}
    (run / "recipe.yaml").write_text(yaml.safe_dump({"kind": "adapter", "policy": policy}))
    return run


@pytest.mark.integration
def test_the_server_loads_the_policy_with_the_runs_policy_options(tmp_path: Path) -> None:
    checkpoint, vlm = hub_named_smolvla(tmp_path)
    run = training_run(tmp_path, checkpoint, {"vlm": str(vlm), "device": "cuda", "task": "stack"})
    settings = ServeSettings("smolvla", str(checkpoint), str(run / "model"), delay=2)
    assert policy_options(settings) == {"vlm": str(vlm), "device": "cpu", "task": "stack"}
    runtime = build_runtime(settings)
    assert runtime.policy.cameras == list(DEFAULT_CAMERAS)
    assert runtime.policy.policy.config.vlm_model_name == str(vlm.resolve())
    explicit = ServeSettings(
        "smolvla", str(checkpoint), str(run / "model"), delay=2, policy_options={}
    )
    with pytest.raises(FrtcUserError, match=f"VLM '{HUB_VLM}' is not available offline"):
        build_runtime(explicit)


def test_a_run_of_another_backend_lends_no_options(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "model").mkdir(parents=True)
    recipe = {"policy": {"backend": "pi05", "options": {"tokenizer": "/tok"}}}
    (run / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    settings = ServeSettings("smolvla", "ckpt", str(run / "model"), delay=2, task="pick")
    assert policy_options(settings) == {"device": "cpu", "task": "pick"}
    assert policy_options(ServeSettings("demo", "ckpt", None, delay=2)) == {"device": "cpu"}


def test_serve_options_update_the_runs_and_leave_device_and_task_to_their_flags(
    tmp_path: Path,
) -> None:
    from frtc_train.serving.setup import with_policy_options

    run = training_run(tmp_path, tmp_path / "ckpt", {"vlm": "/run/vlm", "dtype": "float32"})
    settings = ServeSettings("smolvla", "ckpt", str(run / "model"), delay=2, device="cpu")
    given = with_policy_options(settings, {"dtype": "bfloat16"})
    assert policy_options(given) == {"vlm": "/run/vlm", "dtype": "bfloat16", "device": "cpu"}
    with pytest.raises(FrtcUserError, match=r"--option device=\.\.\. is a flag of serve"):
        with_policy_options(settings, {"device": "cuda"})


def test_the_serve_command_parses_policy_options() -> None:
    import argparse

    from frtc_data.cli.cache_latents import parse_options
    from frtc_train.cli.serve import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--delay", "4", "--option", "vlm=/v", "--option", "steps_hint=3"])
    assert parse_options(args.option) == {"vlm": "/v", "steps_hint": 3}
