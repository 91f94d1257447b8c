"""``python -m dgeo_graph.cli``: the ``dgeo`` command."""

import sys

from dgeo_graph.cli import main

sys.exit(main())
