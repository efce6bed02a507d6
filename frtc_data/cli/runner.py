"""Shared CLI plumbing: verb registry, user-error handling, ``--debug``.

Each verb module exposes ``HELP`` (one line), ``EXAMPLE`` (a command line),
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

from frtc_data.errors import FrtcUserError

USER_ERROR_EXIT = 2
BROKEN_PIPE_EXIT = 141  # what a shell reports for a process ended by SIGPIPE (128 + 13)


def seed_arg(text: str) -> int:
    """An argparse ``type`` for ``--seed``: a non-negative integer (numpy's seeds are)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def _load_verb(module_path: str) -> ModuleType:
    return importlib.import_module(module_path)


def build_parser(prog: str, description: str, verbs: dict[str, str]) -> argparse.ArgumentParser:
    """Build a parser with one sub-command per entry of ``verbs`` (name -> module path)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    for name, module_path in verbs.items():
        module = _load_verb(module_path)
        verb_parser = sub.add_parser(
            name,
            help=module.HELP,
            description=module.HELP,
            epilog=f"example:\n  {module.EXAMPLE}",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        verb_parser.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS
        )  # absent: the top-level flag (frtc-data --debug VERB) stands
        module.add_arguments(verb_parser)
        verb_parser.set_defaults(_run=module.run)
    return parser


def run_cli(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen verb; user errors become one line and exit 2."""
    args = expand_home(parser.parse_args(argv))
    try:
        return int(args._run(args) or 0)
    except FrtcUserError as err:
        # read after the run: a verb that parses flags among its own arguments (frtc-train
        # info RUN k=v --debug) sets args.debug itself
        if bool(getattr(args, "debug", False)) or os.environ.get("FRTC_DEBUG") == "1":
            traceback.print_exc()
        print(f"{parser.prog}: error: {err}", file=sys.stderr)
        return USER_ERROR_EXIT
    except KeyboardInterrupt:
        return interrupted(f"{parser.prog}: interrupted")
    except BrokenPipeError:
        return _stdout_closed()
    except Exception as err:
        if not came_from_interrupt(err):
            raise
        return interrupted(f"{parser.prog}: interrupted")


def expand_home(args: argparse.Namespace) -> argparse.Namespace:
    """``args`` with a leading ``~`` of every path argument expanded: the shell leaves it alone
    in ``--output=~/x`` and in quotes, and a folder named ``~`` would be created instead."""
    for name, value in vars(args).items():
        if isinstance(value, Path):
            setattr(args, name, value.expanduser())
        elif isinstance(value, list) and value and all(isinstance(v, Path) for v in value):
            setattr(args, name, [v.expanduser() for v in value])
    return args


INTERRUPTED_EXIT = 130  # what a shell reports for Ctrl-C (128 + SIGINT)


def came_from_interrupt(err: BaseException) -> bool:
    """``err`` is a Ctrl-C or ``kill`` that a library turned into another exception: ctypes
    reports one raised while it converts a call's arguments as ``ArgumentError: argument 1:
    KeyboardInterrupt`` (MuJoCo's EGL rendering), others chain it as the cause."""
    seen: BaseException | None = err
    for _ in range(8):
        if seen is None:
            return False
        if isinstance(seen, KeyboardInterrupt):
            return True
        if isinstance(seen, ctypes.ArgumentError) and "KeyboardInterrupt" in str(seen):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def interrupted(line: str) -> int:
    """Print ``line`` for an interrupted command and return its exit status (130).

    CPython 3.12 marks a KeyboardInterrupt that ends code run from a string (``exec``/``eval``,
    which libraries use to build classes) as unhandled even when it is caught, and ``python -m``
    then exits by SIGINT instead of with this status; a string ``exec`` that ends normally
    clears that mark.
    """
    print(line, file=sys.stderr)
    exec("pass")  # clears the mark (see above); runs nothing
    return INTERRUPTED_EXIT


def _stdout_closed() -> int:
    """The reader of stdout went away (``frtc-data inspect x --json | head``): stop quietly, as
    other command-line tools do, instead of a traceback (and another at exit's flush)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return BROKEN_PIPE_EXIT
