"""The latent cache: frozen-encoder latents stored as memmaps for fast random access."""
