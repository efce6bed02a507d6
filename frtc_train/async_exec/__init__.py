"""Asynchronous chunk execution in the MuJoCo scene: modes, control loop, metrics, reports.

Modules: :mod:`.modes` (what each execution mode conditions on and executes), :mod:`.loop`
(one closed-loop episode with a simulated inference delay), :mod:`.oracle` (the forked
simulation that sees the execution-time observation), :mod:`.metrics`, :mod:`.evaluate`
(modes x delays x episodes, in worker processes), :mod:`.report` (json, csv, Markdown, PNG)
and :mod:`.rtc` (real-time chunking guidance). Import the submodules directly.
"""
