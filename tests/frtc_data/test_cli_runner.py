"""The CLI runner's exits that every verb shares."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from frtc_data.cli.runner import BROKEN_PIPE_EXIT

ROOT = Path(__file__).resolve().parents[2]


def test_a_reader_that_stops_early_gets_no_traceback(tmp_path: Path) -> None:
    """``frtc-data VERB ... | head``: the verb ends quietly with SIGPIPE's status once its
    reader has gone, for a short output as for a long one."""
    # a verb whose output outgrows what a pipe buffers, run through the shared runner
    script = (
        "import sys\n"
        "from frtc_data.cli import runner\n"
        "sys.exit(runner.run_cli(runner.build_parser('frtc-data', 'x', {'spam': 'spam_verb'})))\n"
    )
    (tmp_path / "spam_verb.py").write_text(
        "HELP = 'print a lot'\n"
        "EXAMPLE = 'frtc-data spam'\n"
        "def add_arguments(parser):\n"
        "    pass\n"
        "def run(args):\n"
        "    for i in range(200_000):\n"
        "        print(f'line {i}')\n"
        "    return 0\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script, "spam"],
        cwd=tmp_path,
        env={"PYTHONPATH": f"{tmp_path}:{ROOT}", "PATH": "/usr/bin:/bin"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    assert proc.stdout.readline() == b"line 0\n"
    proc.stdout.close()  # the reader goes away, as `head -1` does
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == BROKEN_PIPE_EXIT
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


def test_frtc_data_help_does_not_import_torch() -> None:
    """Every verb's parser is built for ``--help`` (and before any error); importing torch
    there cost each frtc-data call 2-3 s before it printed anything."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from frtc_data.cli.main import VERBS, build_parser\n"
        "build_parser('frtc-data', '', VERBS)\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr[-400:]


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_before_or_after_the_verb_shows_the_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    """``frtc-data --debug VERB`` (the top-level usage) and ``VERB --debug`` both show it."""
    from frtc_data.cli.main import main as frtc_data

    monkeypatch.delenv("FRTC_DEBUG", raising=False)
    missing = str(tmp_path / "missing.mcap")
    argv = ["--debug", "inspect", missing] if where == "before" else ["inspect", missing, "--debug"]
    assert frtc_data(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.rstrip().endswith(f"{missing} does not exist")
    assert frtc_data(["inspect", missing]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_frtc_train_info_takes_debug_among_its_overrides(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from frtc_train.cli.main import main as frtc_train

    monkeypatch.delenv("FRTC_DEBUG", raising=False)
    recipe = Path(__file__).resolve().parents[2] / "recipes" / "debug.yaml"
    missing = tmp_path / "no_cache"
    assert frtc_train(["info", str(recipe), f"data.cache={missing}", "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "is not a latent cache" in err and "unrecognized" not in err


_INTERRUPTED_VERB = """
import argparse, ctypes, sys
from frtc_data.cli.runner import run_cli

def run(args):
    if args.how == "exec":  # a library building a class with exec when the signal lands
        exec("raise KeyboardInterrupt", {})
    abs_ = ctypes.CDLL(None).abs
    abs_.argtypes = [ctypes.c_int]
    class Arg:  # MuJoCo's EGL call converting its arguments when the signal lands
        @property
        def _as_parameter_(self):
            raise KeyboardInterrupt
    abs_(Arg())

parser = argparse.ArgumentParser(prog="frtc-data")
parser.add_argument("how")
parser.set_defaults(_run=run)
sys.exit(run_cli(parser))
"""


@pytest.mark.parametrize("how", ["exec", "ctypes"])
def test_an_interrupt_inside_library_code_exits_130_under_python_m(
    tmp_path: Path, how: str
) -> None:
    """``python -m`` (how the demo and the tests run the CLIs) exited by SIGINT (-2) when the
    KeyboardInterrupt of a ``kill`` ended a string ``exec`` (CPython 3.12 marks it unhandled
    even when caught), and with a traceback and exit 1 when ctypes wrapped it in ArgumentError."""
    (tmp_path / "interrupted_verb.py").write_text(_INTERRUPTED_VERB)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    done = subprocess.run(
        [sys.executable, "-m", "interrupted_verb", how], env=env, capture_output=True, text=True
    )
    assert done.returncode == 130, done.stderr[-500:]
    assert done.stderr.strip().splitlines() == ["frtc-data: interrupted"]


def test_a_path_argument_with_a_tilde_the_shell_left_is_the_home_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--output=~/x`` and quoted paths reach frtc with the ``~``: a folder named ``~`` was
    created in the working directory (``record-env`` wrote its dataset home, then crashed)."""
    from frtc_data.cli.main import main
    from tests.fixtures.latent_cache_factory import write_latent_cache

    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    write_latent_cache(tmp_path / "home" / "cache", [3])
    assert main(["cache-info", "~/cache"]) == 0
    assert str(tmp_path / "home" / "cache") in capsys.readouterr().out
    assert main(["cache-info", "~/nothing"]) == 2
    assert f"{tmp_path / 'home' / 'nothing'} is not a latent cache" in capsys.readouterr().err
    assert not (tmp_path / "~").exists()
