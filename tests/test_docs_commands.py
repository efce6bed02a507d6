"""The command lines of the user docs (README.md, docs/*.md) as a contract with the parsers.

A new user copies commands from the docs: every ``frtc-data VERB --flag`` and ``frtc-train VERB
--flag`` they name must be a flag of that verb, a default quoted in a usage line
(``[--episodes 50]``) must be the parser's, the example each ``--help`` prints must parse, and
every ``python -m frtc_train.demo --flag`` and ``make TARGET`` they name must exist.
"""

from __future__ import annotations

import argparse
import importlib
import re
import shlex
from pathlib import Path

import pytest

from frtc_data.cli.main import VERBS as DATA_VERBS
from frtc_train.cli.main import VERBS as TRAIN_VERBS

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
VERB_MODULES = {
    **{("frtc-data", v): m for v, m in DATA_VERBS.items()},
    **{("frtc-train", v): m for v, m in TRAIN_VERBS.items()},
}
# frtc-train VERB ... or frtc-train RECIPE.yaml ... (the train shorthand), up to the end of the
# code span, table cell or line
COMMAND = re.compile(
    r"(frtc-data|frtc-train)\s+(?:--debug\s+)?([a-z][a-z-]*(?![\w/.-])|\S+\.ya?ml)([^`\n|]*)"
)
FLAG = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")
QUOTED_DEFAULT = re.compile(r"\[(--[a-z][a-z0-9-]*) (-?[0-9][0-9.]*(?: [0-9][0-9.]*)*)\]")


def _parser(module_path: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(exit_on_error=False)
    importlib.import_module(module_path).add_arguments(parser)
    return parser


PARSERS = {key: _parser(module) for key, module in VERB_MODULES.items()}


def _lines(path: Path) -> list[tuple[int, str]]:
    """``(line number, line)`` of a doc: a shell continuation (``\\`` + newline) and the
    indented ``[--flag ...]`` rows of a usage line joined to their line."""
    out: list[tuple[int, str]] = []
    pending: tuple[int, str] | None = None
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if pending is not None:
            number, line = pending[0], pending[1] + " " + line.strip()
        pending = (number, line[:-1]) if line.endswith("\\") else None
        if pending is not None:
            continue
        if out and line.startswith(" ") and line.lstrip().startswith("[-"):
            out[-1] = (out[-1][0], out[-1][1] + " " + line.strip())  # a usage line's next row
        else:
            out.append((number, line))
    return out


def _commands() -> list[tuple[str, tuple[str, str], str]]:
    """Every verb command the docs name: ``(where, (prog, verb), the rest of the line)``."""
    found = []
    for path in DOCS:
        for number, line in _lines(path):
            for match in COMMAND.finditer(line):
                prog, verb, rest = match.groups()
                if verb.endswith((".yaml", ".yml")):
                    verb = "train"
                if (prog, verb) in VERB_MODULES:  # prose such as "frtc-train run"
                    found.append((f"{path.relative_to(ROOT)}:{number}", (prog, verb), rest))
    return found


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {s: a for a in parser._actions for s in a.option_strings}


def test_the_docs_name_commands() -> None:
    named = {key for _, key, _ in _commands()}
    assert len(named) >= 10  # the scan finds them (a regex that matches nothing passes below)


def test_every_flag_the_docs_name_is_a_flag_of_its_verb() -> None:
    wrong = []
    for where, key, rest in _commands():
        known = set(_options(PARSERS[key])) | {"--debug", "--help", "-h"}
        wrong += [f"{where}: {' '.join(key)} {f}" for f in FLAG.findall(rest) if f not in known]
    assert not wrong, "flags the docs name that the verb does not take:\n" + "\n".join(wrong)


def test_defaults_quoted_in_usage_lines_are_the_parsers() -> None:
    """``[--episodes 50]`` in a usage line is the value a user gets without the flag."""
    wrong, checked = [], 0
    for where, key, rest in _commands():
        options = _options(PARSERS[key])
        for flag, quoted in QUOTED_DEFAULT.findall(rest):
            default = options[flag].default if flag in options else None
            if default is None:  # resolved at run time (e.g. from the policy): prose says how
                continue
            values = default if isinstance(default, list | tuple) else [default]
            checked += 1
            if [float(v) for v in quoted.split()] != [float(v) for v in values]:
                wrong.append(f"{where}: {' '.join(key)} [{flag} {quoted}], the parser's: {default}")
    assert checked >= 5
    assert not wrong, "\n".join(wrong)


# the docs whose usage lines this suite keeps complete (the others' are checked by their tests)
USAGE_DOCS = ("README.md", "docs/sim.md", "docs/demo_policy.md", "docs/training.md")
USAGE = re.compile(r"(frtc-data|frtc-train) ([a-z][a-z-]*) .*\[--")


def test_usage_lines_name_every_flag_of_their_verb() -> None:
    """A usage line (``frtc-data replay DATASET [--episodes E ...] ...``) is the verb's whole
    synopsis: a flag the parser takes and the line leaves out is one a user never learns of."""
    checked, wrong = 0, []
    for doc in USAGE_DOCS:
        for number, line in _lines(ROOT / doc):
            match = USAGE.match(line)
            key = (match.group(1), match.group(2)) if match else None
            if key is None or key not in PARSERS:
                continue
            checked += 1
            flags = {s for s in _options(PARSERS[key]) if s.startswith("--")}
            missing = sorted(flags - {"--help"} - set(FLAG.findall(line)))
            if missing:
                wrong.append(f"{doc}:{number}: {' '.join(key)} leaves out {missing}")
    assert checked >= 3
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("key", sorted(VERB_MODULES), ids=" ".join)
def test_the_example_of_every_help_parses(key: tuple[str, str]) -> None:
    """``--help`` ends with an example command line; copied as printed, it parses."""
    prog, verb = key
    words = shlex.split(importlib.import_module(VERB_MODULES[key]).EXAMPLE)
    assert words[0] == prog
    args = words[1:]
    if args[0] == verb:
        args = args[1:]
    else:
        assert verb == "train" and args[0].endswith(".yaml")  # the shorthand
    namespace, extra = PARSERS[key].parse_known_args(args)
    assert not [a for a in extra if a.startswith("-")], extra
    assert namespace is not None


def test_demo_flags_the_docs_name_exist() -> None:
    from frtc_train.demo.cli import build_parser

    known = set(_options(build_parser())) | {"--help", "-h"}
    pattern = re.compile(r"frtc_train\.demo((?:\s+(?:--[a-z-]+|[\w:./=\[\]-]+))*)")
    wrong = []
    for path in DOCS:
        for number, line in _lines(path):
            for match in pattern.finditer(line):
                for flag in FLAG.findall(match.group(1)):
                    if flag not in known:
                        wrong.append(f"{path.relative_to(ROOT)}:{number}: {flag}")
    assert not wrong, "\n".join(wrong)


def test_make_targets_the_docs_name_exist() -> None:
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][a-z0-9-]*):", makefile, flags=re.M))
    named = set()
    for path in DOCS:
        named |= set(re.findall(r"`make ([a-z][a-z0-9-]*)", path.read_text()))
    assert named, "no `make TARGET` found in the docs"
    assert named <= targets, sorted(named - targets)
