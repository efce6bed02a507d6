"""`pip install .` (not editable) carries the recipes, presets, sim assets and notebooks."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "frtc_data", "frtc_train", "recipes", "notebooks")
# what the wheel must hold: {path in the wheel: the checkout's file}, one copy of each in git
SHIPPED = {
    **{f"frtc_train/recipes/{p.name}": p for p in (ROOT / "recipes").glob("*.yaml")},
    **{f"frtc_train/notebooks/{p.name}": p for p in (ROOT / "notebooks").glob("*.ipynb")},
    **{f"frtc_data/presets/{p.name}": p for p in (ROOT / "frtc_data/presets").glob("*.yaml")},
    **{f"frtc_data/sim/assets/{p.name}": p for p in (ROOT / "frtc_data/sim/assets").glob("*.xml")},
}


def test_checkout_links_the_packaged_recipes_to_recipes() -> None:
    from frtc_train.demo import stages

    assert (ROOT / "frtc_train" / "recipes").is_symlink()
    assert (ROOT / "frtc_train" / "recipes").resolve() == ROOT / "recipes"
    assert (ROOT / "frtc_train" / "notebooks").resolve() == ROOT / "notebooks"
    # the demo names (and fingerprints) recipes/NAME.yaml, as before the recipes were packaged
    assert stages.RECIPES == ROOT / "recipes"
    assert stages._recipe(stages.POLICY_RECIPE) == ROOT / "recipes" / "demo_policy.yaml"
    assert "frtc_train/recipes/demo_adapter.yaml" in SHIPPED


def _pip(*args: object, cwd: Path) -> None:
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "pip", *map(str, args)],
        cwd=cwd, capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.mark.integration
def test_wheel_ships_the_data_files_and_the_installed_demo_finds_its_recipes(
    tmp_path: Path,
) -> None:
    src = tmp_path / "src"  # a copy: building in place would write build/ into the checkout
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
            shutil.copytree(ROOT / name, src / name, symlinks=True, ignore=ignore)
        else:
            shutil.copy2(ROOT / name, src / name)
    _pip("wheel", "--no-deps", "--no-build-isolation", "-q", "-w", tmp_path / "dist", ".", cwd=src)
    (wheel,) = (tmp_path / "dist").glob("frtc-*.whl")
    with zipfile.ZipFile(wheel) as z:
        for name, original in SHIPPED.items():
            assert z.read(name) == original.read_bytes(), name

    site = tmp_path / "site"
    _pip("install", "--no-deps", "--target", site, wheel, cwd=tmp_path)
    probe = (
        "import frtc_train, frtc_data.presets as p\n"
        "from frtc_train.demo.stages import ADAPTER_RECIPE, POLICY_RECIPE, _recipe\n"
        "print(frtc_train.__file__)\n"
        "print(*(_recipe(n) for n in (POLICY_RECIPE, ADAPTER_RECIPE)), sep='\\n')\n"
        "print(p.resolve_mapping(None, 'frtc-sim').robot_type)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}  # first on sys.path: the installed copy wins
    proc = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path, capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    package, policy, adapter, robot = proc.stdout.split()
    assert Path(package) == site / "frtc_train" / "__init__.py"
    for recipe, name in ((policy, "demo_policy.yaml"), (adapter, "demo_adapter.yaml")):
        assert Path(recipe) == site / "frtc_train" / "recipes" / name
        assert Path(recipe).read_bytes() == (ROOT / "recipes" / name).read_bytes()
    assert robot == "frtc_sim_push"
