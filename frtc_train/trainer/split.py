"""The held-out split every task uses: which episodes train and which are evaluated."""

from __future__ import annotations

from collections.abc import Sequence

from frtc_data.errors import FrtcUserError


def split_episodes(
    episodes: Sequence[int], held_out: int | list[int], source: str
) -> tuple[list[int], list[int]]:
    """``(train, eval)`` episode ids from ``episodes``; ``held_out`` is a count (the last N) or ids.

    ``source`` names where the episodes come from in errors (e.g. ``"the cache /runs/c"``).
    """
    episodes = list(episodes)
    if isinstance(held_out, int):
        if held_out >= len(episodes):
            raise FrtcUserError(
                f"data.eval_episodes={held_out} leaves no training episode ({source} has "
                f"{len(episodes)}); hold out fewer"
            )
        chosen = episodes[len(episodes) - held_out :] if held_out else []
    else:
        twice = sorted({e for e in held_out if held_out.count(e) > 1})
        if twice:
            raise FrtcUserError(
                f"data.eval_episodes lists episode {twice[0]} more than once ({held_out}); "
                "name each held-out episode once"
            )
        missing = sorted(set(held_out) - set(episodes))
        if missing:
            raise FrtcUserError(
                f"data.eval_episodes names episode {missing[0]}, which {source} does not have "
                f"(it has {len(episodes)} episodes)"
            )
        chosen = list(held_out)
    train = [e for e in episodes if e not in set(chosen)]
    if not train:
        raise FrtcUserError("data.eval_episodes holds out every episode; keep some for training")
    return train, chosen
