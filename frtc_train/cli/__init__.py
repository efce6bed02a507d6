"""Command-line entry points of ``frtc-train``."""
