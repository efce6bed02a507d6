"""The end-to-end demo: record -> convert -> policy -> cache -> adapter -> validate.

``python -m frtc_train.demo [--quick] [--output DIR]`` (``make demo`` / ``make demo-quick``).
:mod:`frtc_train.demo.reuse` decides which finished stages are reused,
:mod:`frtc_train.demo.runner` runs the rest, :mod:`frtc_train.demo.stages` lists them.
"""
