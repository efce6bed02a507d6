"""The held-out split both tasks use (frtc_train.trainer.split)."""

import re

import pytest

from frtc_data.errors import FrtcUserError
from frtc_train.trainer.split import split_episodes


def test_a_count_holds_out_the_last_episodes_and_ids_are_kept():
    assert split_episodes([3, 5, 7, 9], 2, "the cache c") == ([3, 5], [7, 9])
    assert split_episodes(range(3), 0, "the dataset d") == ([0, 1, 2], [])


def test_a_list_holds_out_those_ids():
    assert split_episodes([3, 5, 7, 9], [5, 9], "the cache c") == ([3, 7], [5, 9])


@pytest.mark.parametrize(
    ("held_out", "message"),
    [
        (4, "data.eval_episodes=4 leaves no training episode (the cache c has 4)"),
        ([6], "names episode 6, which the cache c does not have (it has 4 episodes)"),
        ([3, 5, 7, 9], "holds out every episode"),
        ([7, 7], "lists episode 7 more than once ([7, 7]); name each held-out episode once"),
    ],
)
def test_impossible_splits_are_user_errors(held_out, message):
    with pytest.raises(FrtcUserError, match=re.escape(message)):
        split_episodes([3, 5, 7, 9], held_out, "the cache c")
