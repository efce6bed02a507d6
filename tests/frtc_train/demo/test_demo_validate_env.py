"""The MetaWorld demo's adapter runs name their env in the recipe (``validate.env``).

Its training stages switch their own validation off (the validate stage runs both adapters),
but the run folders' ``recipe.yaml`` is re-runnable: before ``validate.env`` existed it
validated in the built-in scene, which refuses a MetaWorld policy. The key is left out of the
stages' fingerprints (it changes nothing they write), so a finished MetaWorld demo reuses its
adapters, and the built-in demo's stages are as they were. Nothing here records or trains.
"""

from __future__ import annotations

from pathlib import Path

from frtc_train.demo.metaworld import FULL, QUICK, build_metaworld_stages
from frtc_train.demo.sizes import QUICK as SCENE_QUICK
from frtc_train.demo.stages import build_stages
from frtc_train.recipe import load_recipe

ENV = "metaworld:reach-v3"


def test_the_metaworld_adapters_recipe_validates_in_its_env(tmp_path: Path) -> None:
    for size in (FULL, QUICK):
        by_name = {s.name: s for s in build_metaworld_stages(size, tmp_path / "mw", ENV)}
        for name in ("adapter", "ablation"):
            words = by_name[name].command.split()
            assert f"validate.env={ENV}" in words and "validate.enabled=false" in words
            recipe = load_recipe(words[1], words[2:])  # the stage's own recipe and overrides
            assert recipe.task.validate.env == ENV
            assert not any("validate.env" in a for a in by_name[name].config["argv"])
    for stage in build_stages(SCENE_QUICK, tmp_path / "demo"):  # the built-in demo: none
        assert "validate.env" not in stage.command
