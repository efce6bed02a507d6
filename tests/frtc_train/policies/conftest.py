"""Fixtures of the VLA backend tests: ``tiny`` (``{"smolvla": folder, "pi05": folder}``, built
once per module) and ``backend`` (each backend name in turn). A module may define its own."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fixtures.tiny_vla_folders import BUILDERS


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("tiny")
    return {name: build(root / name / "pretrained_model") for name, build in BUILDERS.items()}


@pytest.fixture(params=list(BUILDERS))
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)
