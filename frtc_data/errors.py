"""User-facing errors: one clear line, exit status 2, no traceback (``--debug`` shows it)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class FrtcUserError(Exception):
    """A mistake the user can fix (bad input, bad mapping, missing topic).

    The message is one line that names the problem and what to do about it.
    """


class RecordingError(FrtcUserError):
    """A recording cannot be read (corrupt, empty, unsupported)."""


class TruncatedRecordingError(RecordingError):
    """A recording ends early; ``--salvage`` converts its readable prefix."""


class MappingError(FrtcUserError):
    """A mapping or recipe file is wrong (unknown key, bad value, missing topic)."""


def closest(name: str, candidates: Iterable[str], n: int = 3) -> list[str]:
    """Return up to ``n`` candidates closest to ``name`` (for "did you mean" hints)."""
    pool = list(candidates)
    found = difflib.get_close_matches(name, pool, n=n, cutoff=0.4)
    if not found:
        lowered = name.lower()
        found = [c for c in pool if lowered in c.lower() or c.lower() in lowered][:n]
    return found


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Format a " (did you mean 'x'?)" hint, or an empty string when nothing is close."""
    found = closest(name, candidates, n=3)
    if not found:
        return ""
    return " (did you mean " + " or ".join(f"'{c}'" for c in found) + "?)"


def one_line(err: BaseException, limit: int | None = None) -> str:
    """An exception's message on one line (whitespace folded), at most ``limit`` characters;
    its type's name when it has no message. For quoting a library's error inside ours."""
    return " ".join(str(err).split())[:limit] or type(err).__name__
