"""Which demo folder the notebooks read (``frtc_train.demo.notebook.demo_dir``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.demo.notebook import ENV_VAR, demo_dir


def _checkout(tmp_path: Path) -> Path:
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (tmp_path / "notebooks").mkdir()
    return tmp_path


def _finished(folder: Path, *parts: str) -> Path:
    for part in parts:
        (folder / part).mkdir(parents=True, exist_ok=True)
    return folder


def test_full_demo_preferred_over_quick(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    root = _checkout(tmp_path)
    _finished(root / "outputs" / "demo", "cache", "dataset")
    _finished(root / "outputs" / "demo-quick", "cache", "dataset")
    assert demo_dir("cache", start=root / "notebooks") == root / "outputs" / "demo"


def test_quick_demo_when_full_lacks_the_stage(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    root = _checkout(tmp_path)
    _finished(root / "outputs" / "demo", "dataset")  # a full run still going: no cache yet
    _finished(root / "outputs" / "demo-quick", "cache", "dataset")
    assert demo_dir("cache", start=root / "notebooks") == root / "outputs" / "demo-quick"


def test_no_demo_names_both_folders_and_the_fix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    root = _checkout(tmp_path)
    with pytest.raises(FrtcUserError, match=r"demo-quick.*holds cache.*make demo"):
        demo_dir("cache", start=root / "notebooks")
    with pytest.raises(FrtcUserError, match="no finished demo"):
        demo_dir(start=root / "notebooks")  # not even an empty folder to point at


def test_env_var_wins_and_is_checked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = _checkout(tmp_path)
    _finished(root / "outputs" / "demo", "cache")
    mine = _finished(tmp_path / "mine", "cache")
    monkeypatch.setenv(ENV_VAR, str(mine))
    assert demo_dir("cache", start=root) == mine
    with pytest.raises(FrtcUserError, match=rf"adapter.*{ENV_VAR}="):
        demo_dir("adapter/model", start=root)
