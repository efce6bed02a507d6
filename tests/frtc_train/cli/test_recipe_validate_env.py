"""A recipe's ``validate.env`` / ``validate.task``: the in-training validation runs where
``frtc-train validate --env NAME --task TEXT`` runs.

Before: the ``validate:`` section had no ``env`` key (``unknown key 'validate.env'``), so the
validation a MetaWorld adapter's training ended with ran in the built-in scene, which refused
its policy; the docs told users to switch it off. Tiny real models (an untrained demo policy
and pi0.5 on MetaWorld's ``corner2`` camera and 4-wide state and action), episodes of a few
steps. The MetaWorld runs need ``pip install frtc[metaworld]``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from frtc_train.cli.main import main
from frtc_train.recipe import load_recipe

RECIPES = Path(__file__).resolve().parents[3] / "recipes"
DEBUG, METAWORLD = RECIPES / "debug.yaml", RECIPES / "metaworld_adapter.yaml"
ENV = "metaworld:push-v3"
CAMERA = "observation.images.corner2"
POLICY = ["policy.backend=demo", "policy.checkpoint=unused"]
SECTION = ["validate.delays=[2]", "validate.episodes=1", "validate.execute=4",
           "validate.max_seconds=0.05"]  # fmt: skip
DELTA = ["adapter.rollforward.mode=delta", "adapter.rollforward.state_dims=[0,1,2]",
         "adapter.rollforward.action_dims=[0,1,2]"]  # fmt: skip


def test_the_section_takes_an_env_and_a_task() -> None:
    extra = [f"validate.env={ENV}", "validate.task=push it"]
    section = load_recipe(DEBUG, [*POLICY, *extra]).task.validate
    assert (section.env, section.task) == (ENV, "push it")
    plain = load_recipe(DEBUG, [*POLICY, "validate.episodes=1"]).task.validate
    assert (plain.env, plain.task) == (None, None)  # the built-in scene, its preset's task


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        (["validate.env=metaword:push-v3"],
         "validate.env: --env 'metaword:push-v3' is not SUITE:TASK"),
        ([f"validate.env={ENV}", "validate.scene=push"],
         "validate.scene ('push') is a built-in scene and validate.env"),
        (["validate.evn=x"], "did you mean 'validate.env'"),
    ],
)  # fmt: skip
def test_a_wrong_env_is_refused_before_training(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], section: list[str], expected: str
) -> None:
    out = tmp_path / "run"
    argv = [str(DEBUG), f"data.cache={tmp_path / 'cache'}", f"output_dir={out}", *POLICY]
    assert main([*argv, *section]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()  # nothing trained, nothing written


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        (["validate.env=metaworld:psh-v3"],
         "validate.env: unknown MetaWorld task 'psh-v3' (did you mean push-v3"),
        ([f"validate.env={ENV}", "validate.modes=[futurertc/true_robot_front]"],
         "mode futurertc/true_robot_front pictures the robot and the objects"),
    ],
)  # fmt: skip
def test_what_validate_env_refuses_is_refused_before_training(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], section: list[str], expected: str
) -> None:
    pytest.importorskip("metaworld")
    out = tmp_path / "run"
    argv = [str(DEBUG), f"data.cache={tmp_path / 'cache'}", f"output_dir={out}", *POLICY]
    assert main([*argv, *section]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


def _env_task() -> str:
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    return str(TASK_DESCRIPTIONS["push-v3"])


def _results(folder: Path) -> dict[str, Any]:
    results: dict[str, Any] = json.loads((folder / "results.json").read_text())
    return results


def test_a_metaworld_adapters_recipe_validates_in_metaworld(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``frtc-train recipes/metaworld_adapter.yaml`` (scaled down): trains, then validates the
    export in MetaWorld with the env's own instruction, as ``validate --env`` does."""
    pytest.importorskip("metaworld")
    from frtc_train.policies.demo_policy.model import DemoPolicy, save_demo_policy
    from tests.fixtures.latent_cache_factory import write_latent_cache
    from tests.fixtures.validation_factory import DIM, GRID, tiny_policy_net

    net = tiny_policy_net(8, cameras=[CAMERA])
    policy = save_demo_policy(net, tmp_path / "policy")
    cache = write_latent_cache(
        tmp_path / "cache", [14, 12, 11], cameras={CAMERA: ((GRID[0], GRID[1]), DIM, "float16")},
        state_dim=4, action_dim=4, values="random", encoder=DemoPolicy(net).encoder_identity(),
    )  # fmt: skip
    out = tmp_path / "run"
    argv = [str(METAWORLD), f"data.cache={cache}", f"output_dir={out}", "device=cpu"]
    argv += [f"policy.checkpoint={policy}", "data.chunk_size=8", "data.d_max=4"]
    argv += ["adapter.rollforward.gain=1.0"]  # random data: no gain to fit
    argv += ["data.eval_episodes=1", "train.steps=2", "train.batch_size=4", "train.log_every=1"]
    argv += ["train.progress=false", "eval.batches=1", "eval.batch_size=4", "validate.workers=1"]
    argv += [*SECTION, "validate.modes=[sync,futurertc,oracle]"]
    assert main(argv) == 0
    assert f"runs frtc-train validate {out} --env {ENV}" in capsys.readouterr().out
    results = _results(out / "validation")
    settings = results["settings"]
    assert settings["env"] == ENV and settings["task"] == _env_task()
    assert settings["jpeg_quality"] is None  # the env's frames are observed as rendered
    assert settings["adapter_dir"] == str(out / "model")
    assert [(r["mode"], r["delay"]) for r in results["rows"]] == [
        ("sync", 2), ("futurertc", 2), ("oracle", 2),
    ]  # fmt: skip
    assert [e["steps"] for e in results["episodes"]] == [4, 4, 4]  # 0.05 s at MetaWorld's 80 Hz
    assert f"# Asynchronous execution in {ENV}" in (out / "validation" / "results.md").read_text()
    saved = load_recipe(out / "recipe.yaml").task.validate  # the resolved recipe re-runs it
    assert saved.env == ENV


def test_the_section_validates_a_vla_in_metaworld_with_the_recipes_options(
    tmp_path: Path,
) -> None:
    """A pi0.5 whose prompt tokenizer lives elsewhere (the recipe's ``policy.options``), its
    adapter validated by the recipe's section in MetaWorld under ``validate.task``."""
    pytest.importorskip("metaworld")
    from frtc_train.adapter import FutureRTCAdapter
    from frtc_train.cli.train import validate_after_training
    from frtc_train.recipe import save_recipe
    from frtc_train.testing.tiny_vla import build_tiny_pi05
    from tests.fixtures.validation_factory import tiny_metaworld_adapter_config

    layout: dict[str, Any] = {"cameras": [CAMERA], "image_shape": (3, 24, 24)}
    layout |= {"state_dim": 4, "action_dim": 4}
    checkpoint = build_tiny_pi05(tmp_path / "pi05", **layout)
    tokenizer = (checkpoint / "tokenizer").rename(tmp_path / "paligemma")
    config = tiny_metaworld_adapter_config(CAMERA)
    run = tmp_path / "run"
    FutureRTCAdapter(config).save_pretrained(run / "model")
    overrides = [f"output_dir={run}", "data.chunk_size=8", *DELTA, "policy.backend=pi05"]
    overrides += [f"policy.checkpoint={checkpoint}", f"policy.options={{tokenizer: {tokenizer}}}"]
    overrides += [*SECTION, f"validate.env={ENV}", "validate.task=Push the puck to the goal"]
    overrides += ["validate.modes=[futurertc]"]
    recipe = load_recipe(DEBUG, overrides)
    save_recipe(recipe, run)  # as the trainer leaves it in the run folder
    assert validate_after_training(recipe, run) == 0
    settings = _results(run / "validation")["settings"]
    assert settings["env"] == ENV and settings["policy_backend"] == "pi05"
    assert settings["task"] == "Push the puck to the goal"  # not the env's own
    assert settings["policy_options"] == {"tokenizer": str(tokenizer)}
    assert settings["image_size"] == [24, 24]  # the checkpoint's training frames
