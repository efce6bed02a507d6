"""validate / evaluate-policy refuse a bad option with one line that names the option."""

from __future__ import annotations

from pathlib import Path

import pytest

from frtc_train.cli.main import main
from tests.fixtures.validation_factory import write_models

FAST = ["--episodes", "1", "--max-seconds", "0.4", "--quiet"]


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return write_models(tmp_path_factory.mktemp("models"), d_max=8)


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_a_delay_beyond_the_adapters_d_max_names_the_delay_and_the_mode(
    models: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # d = 10 <= K = 10 fits the window, but the adapter was trained for d <= 8: the modes it
    # serves are refused (naming --delays and the mode), the baselines are offered
    policy, adapter = models
    out = tmp_path / "out"
    err = _refused(capsys, ["validate", str(adapter), "--policy", str(policy), *FAST,
                            "--delays", "2", "10", "--execute", "10", "--modes", "sync",
                            "futurertc", "--output", str(out)])  # fmt: skip
    assert "--delays 10: mode futurertc runs the adapter" in err, err
    assert "d_max = 8" in err and "pass --delays up to 8" in err, err
    assert "(--modes sync run there)" in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--execute", "0", "--delays", "0", "--modes", "sync"],
         "--execute must be >= 1 action per chunk, got 0"),
        (["--delays", "2", "--modes", "sync", "--videos", "1", "--video-modes", "synk"],
         "--video-modes: unknown mode 'synk' (did you mean 'sync'"),
        (["--delays", "2", "--modes", "sync", "--size", "0", "0"],
         "image size 0x0 (--size H W) is outside 8..2048 pixels"),
        (["--delays", "2", "--modes", "sync", "--jpeg-quality", "101"],
         "jpeg_quality (--jpeg-quality) must be in 1..100, got 101"),
    ],
)  # fmt: skip
def test_validate_names_the_option(
    models: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    argv: list[str], message: str,
) -> None:  # fmt: skip
    policy, adapter = models
    argv = ["validate", str(adapter), "--policy", str(policy), *FAST, *argv,
            "--output", str(tmp_path / "out")]  # fmt: skip
    assert message in _refused(capsys, argv)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--delay", "-1"], "--delay must be >= 0 control steps, got -1"),
        (["--execute", "0"], "--execute must be >= 1 action per chunk, got 0"),
    ],
)
def test_evaluate_policy_names_the_option(
    models: tuple[Path, Path], capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    policy, _ = models
    assert message in _refused(capsys, ["evaluate-policy", str(policy), *FAST, *argv])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--horizon", "4"], "--horizon 4: the expert's A[d:d+K] rows execute up to action 16"),
        (["--horizon", "10", "--delays", "4"], "pass --horizon 12 or more"),
        (["--horizon", "0"], "--horizon must be >= 1 action, got 0"),
    ],
)
def test_an_expert_chunk_shorter_than_its_window_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    # K = 8 (the default): a chunk of 4 ran out of actions mid-window (IndexError), one of 10
    # at d = 4 did as soon as an episode lasted past its third chunk
    out = tmp_path / "out"
    argv = ["validate", "--expert", "steady", "--analysis", "misalignment", "--episodes", "1",
            "--max-seconds", "3", "--quiet", "--output", str(out), *argv]  # fmt: skip
    assert message in _refused(capsys, argv)
    assert not out.exists()


@pytest.mark.parametrize(
    "extra",
    [["--modes", "sync"], ["--videos", "2"], ["--jpeg-quality", "0"], ["--task", "push it"]],
)
def test_options_the_expert_table_has_no_use_for_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str]
) -> None:
    # they were silently ignored: the table did not hold what they asked for
    out = tmp_path / "out"
    argv = ["validate", "--expert", "steady", "--analysis", "misalignment", "--episodes", "1",
            "--delays", "2", "--max-seconds", "0.4", "--quiet", "--output", str(out),
            *extra]  # fmt: skip
    assert f"{extra[0]} does not apply to --expert" in _refused(capsys, argv)
    assert not out.exists()


def test_validate_in_process_gives_back_the_torch_thread_count(
    models: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """validate runs on one torch thread; an in-process caller (the demo, a notebook) trained
    its next models on that one thread before."""
    import torch

    policy, adapter = models
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        _refused(capsys, ["validate", str(adapter), "--policy", str(policy), *FAST,
                          "--delays", "2", "10", "--execute", "10", "--modes", "futurertc",
                          "--output", str(tmp_path / "out")])  # fmt: skip
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
