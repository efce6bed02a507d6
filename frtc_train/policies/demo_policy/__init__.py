"""The demo policy (``backend: demo``): a small flow-matching action-chunk policy.

:mod:`.model` (the network, its checkpoint folder and the :class:`FrozenPolicy` backend),
:mod:`.data` (a converted dataset decoded into memory) and :mod:`.task` (the ``kind: policy``
training task). Import the submodules directly (the backend registry imports :mod:`.model`
lazily).
"""
