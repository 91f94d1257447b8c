"""``python -m dgeo_graph``: the ``dgeo`` command."""

import sys

from dgeo_graph.cli import main

sys.exit(main())
