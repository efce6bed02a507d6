"""frtc benchmarks: ``python -m benchmarks.run [names...]`` (never run by the tests)."""
