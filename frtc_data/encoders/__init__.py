"""Frozen image encoders: uint8 frames -> latent token grids, chosen by name."""
