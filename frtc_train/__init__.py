"""frtc trainer: frozen policies, adapter, losses, training loop."""
