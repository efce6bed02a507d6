"""How a library's error is quoted inside frtc's one-line messages."""

from __future__ import annotations

from frtc_data.errors import one_line


def test_one_line_folds_a_multi_line_message_and_cuts_it() -> None:
    err = ValueError("Error(s) in loading state_dict:\n\tsize mismatch for w:\n   got [3]")
    assert one_line(err) == "Error(s) in loading state_dict: size mismatch for w: got [3]"
    assert one_line(err, 14) == "Error(s) in lo"


def test_one_line_of_an_empty_message_names_the_error() -> None:
    assert one_line(KeyError()) == "KeyError"
    assert one_line(OSError("  \n ")) == "OSError"
