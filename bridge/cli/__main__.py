"""``python -m bridge.cli``: how ``hmvfas run`` starts its children (works without ``hmvfas`` on PATH)."""

import sys

from bridge.cli import main

sys.exit(main())
