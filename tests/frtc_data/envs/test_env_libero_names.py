"""``--env libero:SUITE``: a misspelt LIBERO suite names the suite meant (LIBERO itself cannot
run next to frtc's MuJoCo, docs/metaworld.md "LIBERO")."""

from __future__ import annotations

import pytest

from frtc_data.envs import make_env
from frtc_data.errors import FrtcUserError


@pytest.mark.parametrize(
    ("bad", "meant"),
    [("spatial", "libero_spatial"), ("LIBERO_GOAL", "libero_goal"), ("libero-10", "libero_10")],
)
def test_a_misspelt_libero_suite_names_the_suite(bad: str, meant: str) -> None:
    hint = f"unknown LIBERO suite '{bad}' \\(did you mean '{meant}'"
    with pytest.raises(FrtcUserError, match=hint):
        make_env(f"libero:{bad}")
