"""The serving tests' shared server."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.fixtures.serving_robot import serving


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[object, str]]:
    """``(servicer, address)`` of a server on a free loopback port (LeRobot logs in a temp dir)."""
    cwd = Path.cwd()
    os.chdir(tmp_path_factory.mktemp("serve"))  # LeRobot's server logs into ./logs
    try:
        with serving(obs_queue_timeout=5.0) as served:
            yield served
    finally:
        os.chdir(cwd)
