"""The one trainer of ``frtc-train``: loop, checkpoints, DDP, logs, optimiser, the task protocol.

What every task shares lives here; a task (the adapter: :mod:`frtc_train.adapter.task`, the
demo policy: :mod:`frtc_train.policies.demo_policy.task`) lives with its model.
"""
