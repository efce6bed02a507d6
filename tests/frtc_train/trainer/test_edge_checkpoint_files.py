"""A run folder whose checkpoint files were damaged after the run (a full disk, an editor, a
copy that changed modes): resume and ``frtc-train info`` end in one line naming the file and
an older checkpoint, and a damaged ``checkpoints/latest`` pointer falls back to the highest
step."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.cli.main import main
from frtc_train.trainer import checkpoint
from tests.fixtures.debug_runs import DEBUG, debug_cache, steps_logged, train_debug
from tests.fixtures.processes import honour_file_modes

STATE = Path("checkpoints") / "step_00000004" / checkpoint.STATE_FILE
OLDER = "resume from an older one (resume=checkpoints/step_00000002)"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return debug_cache(tmp_path_factory.mktemp("cache") / "cache", [12, 10, 9])


@pytest.fixture(scope="module")
def trained(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished debug run (checkpoints at steps 2 and 4)."""
    out = tmp_path_factory.mktemp("trained") / "run"
    train_debug(cache, out)
    return out


@pytest.fixture
def run(trained: Path, tmp_path: Path) -> Path:
    """A copy of the finished run this test may damage."""
    return Path(shutil.copytree(trained, tmp_path / "run"))


def state_of(run: Path) -> dict[str, object]:
    data: dict[str, object] = json.loads((run / STATE).read_text())
    return data


@pytest.mark.parametrize(
    ("damage", "expected"),
    [
        (b"\x80\xbc\x01 not text", "is corrupt ('utf-8' codec can't decode byte 0x80"),
        (b"[1, 2]", "is corrupt (it holds a list, not a mapping)"),
        ("no step", "is corrupt (its 'step' is None, not an integer)"),
        ("world_size null", "is corrupt (its 'world_size' is None, not an integer)"),
        ("step as text", "is corrupt (its 'step' is '4', not an integer)"),
        (b'{"format": "frtc-trainer-c', "is corrupt (Unterminated string"),
    ],
)
def test_a_damaged_trainer_state_is_named_with_an_older_checkpoint(
    run: Path, cache: Path, capsys: pytest.CaptureFixture[str], damage: object, expected: str
) -> None:
    """Bytes that are not UTF-8 and a state without its step or world size ended in a
    UnicodeDecodeError, KeyError or TypeError traceback (resume and info alike)."""
    state = state_of(run)
    if damage == "no step":
        state.pop("step")
    elif damage == "world_size null":
        state["world_size"] = None
    elif damage == "step as text":
        state["step"] = "4"
    (run / STATE).write_bytes(damage if isinstance(damage, bytes) else json.dumps(state).encode())
    for argv in ([str(DEBUG), f"data.cache={cache}", f"output_dir={run}", "train.steps=6"],
                 ["info", str(run / STATE.parent)]):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"frtc-train: error: {run / STATE} {expected}"), err
        assert err.endswith(OLDER) and len(err.splitlines()) == 1, err
    assert main(["info", str(run), "--repeats", "1"]) == 0  # the run: at the older checkpoint
    out = capsys.readouterr().out
    assert "step 2 of 4: stopped at its newest usable checkpoint" in out
    assert f"damaged     {run / STATE} {expected}" in out
    train_debug(cache, run, "resume=checkpoints/step_00000002")  # the older one, as named
    assert steps_logged(run) == [1, 2, 3, 4]


def test_an_unreadable_trainer_state_is_a_read_error(run: Path, cache: Path) -> None:
    """It was reported as "cannot write .../trainer_state.json (Permission denied)"."""
    (run / STATE).chmod(0o000)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "frtc_train.cli.main", str(DEBUG), f"data.cache={cache}",
             f"output_dir={run}", "train.steps=6"],
            capture_output=True, text=True, timeout=300, preexec_fn=honour_file_modes,
            env=dict(os.environ, OMP_NUM_THREADS="1"),
        )  # fmt: skip
    finally:
        (run / STATE).chmod(0o644)
    err = done.stderr.strip().splitlines()[-1]
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert err == (
        f"frtc-train: error: {run / STATE} cannot be read (Permission denied); make it "
        f"readable, or {OLDER}"
    )


@pytest.mark.parametrize(
    "pointer", [b"\x80\x81\x82garbage", b"../elsewhere\n", b"step_00000099\n", "folder"]
)
def test_a_damaged_latest_pointer_falls_back_to_the_highest_step(
    run: Path, pointer: object
) -> None:
    """A pointer that is not UTF-8 ended in a UnicodeDecodeError traceback (an unreadable one
    in a PermissionError); one naming a folder outside checkpoints/ was followed."""
    latest = run / "checkpoints" / checkpoint.LATEST_FILE
    latest.unlink()
    if pointer == "folder":
        latest.mkdir()
    else:
        assert isinstance(pointer, bytes)
        latest.write_bytes(pointer)
    elsewhere = run / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / checkpoint.STATE_FILE).write_text("{}")
    root = run / "checkpoints"
    assert checkpoint.latest_checkpoint(root) == root / "step_00000004"


def test_a_state_without_its_optimizer_is_refused_in_one_line(run: Path) -> None:
    state = state_of(run)
    state["optimizer"] = {"param_groups": []}
    (run / STATE).write_text(json.dumps(state))
    with pytest.raises(FrtcUserError, match="lacks param_groups or scalars"):
        checkpoint.read_state(run / STATE.parent)
