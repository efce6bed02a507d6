"""Serving a frozen policy + FutureRTC adapter over LeRobot's async-inference gRPC protocol.

Modules: :mod:`~frtc_train.serving.server` (the ``PolicyServer`` subclass, ``listen``,
``start_server`` and ``stop_server``), :mod:`~frtc_train.serving.setup` (folders -> runtime ->
listening server), :mod:`~frtc_train.serving.observations` (checking what clients send) and
:mod:`~frtc_train.serving.actions` (the committed actions). Nothing is imported here: LeRobot's
server module writes ``./logs`` when it is imported.
"""
