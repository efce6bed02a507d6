"""Command-line entry points of ``frtc-data``: one module per verb."""
