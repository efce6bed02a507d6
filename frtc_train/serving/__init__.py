"""Serving a frozen policy + FutureRTC adapter over LeRobot's async-inference gRPC protocol."""

from frtc_train.serving.actions import ActionLog, hold_action
from frtc_train.serving.observations import ObservationError
from frtc_train.serving.server import FutureRTCPolicyServer, start_server

__all__ = ["ActionLog", "FutureRTCPolicyServer", "ObservationError", "hold_action", "start_server"]
