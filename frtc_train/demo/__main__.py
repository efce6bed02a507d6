"""``python -m frtc_train.demo``: see :mod:`frtc_train.demo.cli`."""

import sys

from frtc_train.demo.cli import main

sys.exit(main())
