"""An infinite number in a recipe is refused by the loader, naming its key, like NaN: ``inf``
passes every ``>= 0`` check and used to end training with "the loss is nan ... check the cache"
(``optim.lr=.inf``) or never end a validation episode (``validate.max_seconds=.inf``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.cli.main import main
from frtc_train.recipe import RecipeError, load_recipe

DEBUG = Path(__file__).resolve().parents[3] / "recipes" / "debug.yaml"


@pytest.mark.parametrize(
    ("override", "key", "shown"),
    [("optim.lr=.inf", "optim.lr", "inf"), ("loss.state=.inf", "loss.state", "inf"),
     ("train.grad_clip=.Inf", "train.grad_clip", "inf"),
     ("optim.weight_decay=1e400", "optim.weight_decay", "inf"),
     ("validate.max_seconds=.inf", "validate.max_seconds", "inf")],
)  # fmt: skip
def test_an_infinite_value_is_refused_naming_its_key(override: str, key: str, shown: str) -> None:
    extra = ["policy.backend=demo", "policy.checkpoint=p"] if key.startswith("validate") else []
    with pytest.raises(RecipeError) as info:
        load_recipe(DEBUG, [override, *extra])
    assert str(info.value) == f"recipe {DEBUG}: '{key}' is {shown}; give a finite number"


def test_an_infinite_value_in_the_yaml_fails_the_dry_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text(DEBUG.read_text().replace("  lr: 1.0e-3\n", "  lr: .inf\n"))
    assert main([str(recipe), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"recipe {recipe}: 'optim.lr' is inf; give a finite number" in err
