"""``frtc-train --help`` (and a verb's) stays fast: building its parser must not import torch.

Importing torch cost every ``frtc-train`` call about 3 s before it printed anything (``info``
imported the adapter at module level, and every verb's parser was built for each call). As
``frtc-data``'s test in tests/frtc_data/test_cli_runner.py, read from a fresh interpreter.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from frtc_train.cli.main import VERBS

CODE = (
    "import contextlib, io, sys\n"
    "from frtc_train.cli.main import main\n"
    "out = io.StringIO()\n"
    "with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):\n"
    "    main(sys.argv[1:])\n"
    "assert out.getvalue().startswith('usage: frtc-train'), out.getvalue()[:200]\n"
    "print('torch' in sys.modules)\n"
)


def _imports_torch(*argv: str) -> bool:
    out = subprocess.run(
        [sys.executable, "-c", CODE, *argv], capture_output=True, text=True, check=True
    )
    return out.stdout.strip() == "True"


def test_frtc_train_help_does_not_import_torch() -> None:
    assert not _imports_torch("--help")
    assert not _imports_torch("-h", "info")  # still the list of verbs


@pytest.mark.parametrize("verb", list(VERBS))
def test_a_verbs_help_does_not_import_torch(verb: str) -> None:
    assert not _imports_torch(verb, "--help")
