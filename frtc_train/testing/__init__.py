"""Test helpers that ship with frtc (tiny offline models for backend tests and demos)."""
