"""``python -m dgeo_graph.cli``: the ``dgeo`` command."""

import sys

from dgeo_graph.cli.main import main

sys.exit(main())
