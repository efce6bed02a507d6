"""Several episodes of one mode run side by side, their policy calls batched.

A small policy on a CPU spends most of an episode in per-call overhead: one chunk for 16
episodes costs little more than one chunk for one. :func:`run_side_by_side` advances every
episode's :func:`~frtc_train.simeval.loop.episode_loop` to its next request, answers all
outstanding requests of a kind with one runtime call (``start_episodes``, ``next_chunks``,
``encode_many``) and repeats until every episode has ended. Each episode has its own
environment and its own flow-noise generator, so it follows the same rules and the same noise
as when run alone; only float rounding of the batched products may differ in the last bit
(results are reproducible for a given grouping of episodes).
"""

from __future__ import annotations

from typing import Any

from frtc_train.policies.base import latent_row
from frtc_train.runtime.futurertc import ChunkRequest, EpisodeState, FutureRTCRuntime
from frtc_train.simeval.loop import EncodeRequest, EpisodeLoop, EpisodeStart, EpisodeTrace, Request


def run_side_by_side(loops: list[EpisodeLoop], runtime: FutureRTCRuntime) -> list[EpisodeTrace]:
    """Drive ``loops`` (from :func:`~frtc_train.simeval.loop.episode_loop`, each with its own
    environment) to their ends with ``runtime``; their traces in the same order."""
    states: dict[int, EpisodeState] = {}
    traces: dict[int, EpisodeTrace] = {}
    replies: dict[int, Any] = dict.fromkeys(range(len(loops)))  # send(None) starts a loop
    while replies:
        requests: dict[int, Request] = {}
        for i, reply in replies.items():
            try:
                requests[i] = loops[i].send(reply)
            except StopIteration as stop:
                traces[i] = stop.value
        replies = _answer(runtime, requests, states)
    return [traces[i] for i in range(len(loops))]


def _answer(
    runtime: FutureRTCRuntime, requests: dict[int, Request], states: dict[int, EpisodeState]
) -> dict[int, Any]:
    """One batched runtime call per kind of request; the reply of every episode that asked."""
    replies: dict[int, Any] = {}
    starts = {i: r for i, r in requests.items() if isinstance(r, EpisodeStart)}
    if starts:
        started = runtime.start_episodes(
            [r.images for r in starts.values()], [r.seed for r in starts.values()]
        )
        for i, state in zip(starts, started, strict=True):
            states[i], replies[i] = state, None
    chunks = {i: r for i, r in requests.items() if isinstance(r, ChunkRequest)}
    if chunks:
        plans = runtime.next_chunks(list(chunks.values()), [states[i] for i in chunks])
        replies.update(zip(chunks, plans, strict=True))
    encodes = {i: r for i, r in requests.items() if isinstance(r, EncodeRequest)}
    if encodes:
        latents = runtime.encode_many([r.images for r in encodes.values()])
        replies.update({i: latent_row(latents, n) for n, i in enumerate(encodes)})
    return replies
