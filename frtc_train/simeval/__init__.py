"""Simulated evaluation: a frozen policy (and adapters) in closed loop in the MuJoCo scene.

Modules: :mod:`.modes` (what each execution mode conditions on and executes), :mod:`.loop`
(one closed-loop episode with a simulated inference delay), :mod:`.oracle` (the forked
simulation that sees the execution-time observation), :mod:`.metrics`, :mod:`.validation`
(``frtc-train validate``: modes x delays x episodes, in worker processes), :mod:`.report`
(json, csv, Markdown, PNG), :mod:`.videos` (side-by-side mode videos), :mod:`.sync_eval`
(``frtc-train evaluate-policy``: synchronous success rate) and :mod:`.recording`
(``frtc-train record-rollouts``: the policy's own asynchronous episodes as recordings).
Import the submodules directly.
"""
