"""The one trainer of ``frtc-train``: loop, checkpoints, DDP, logs, and the task kinds."""
