"""Frozen flow-matching policies behind one protocol (demo, SmolVLA, pi0.5)."""
