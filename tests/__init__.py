"""frtc's test suite: ``tests/frtc_data/...`` and ``tests/frtc_train/...`` mirror the packages."""
