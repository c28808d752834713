"""``python -m wavejax ...``: the ``wavejax`` command, for environments where its script is not installed."""

import sys

from wavejax.cli import main

sys.exit(main())
