"""``python -m bt_search.cli``: the same as ``bt-search``."""

import sys

from bt_search.cli import main

sys.exit(main())
