"""The FutureRTC adapter (DESIGN.md "Adapter"): State Correction + Observation Prediction."""

from frtc_train.adapter.config import AdapterConfig, CameraLayout
from frtc_train.adapter.model import AdapterOutput, FutureRTCAdapter
from frtc_train.adapter.normalization import AdapterStats, StateTuples, stats_from_cache
from frtc_train.adapter.summary import adapter_summary, count_parameters

__all__ = [
    "AdapterConfig",
    "AdapterOutput",
    "AdapterStats",
    "CameraLayout",
    "FutureRTCAdapter",
    "StateTuples",
    "adapter_summary",
    "count_parameters",
    "stats_from_cache",
]
