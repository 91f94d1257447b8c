"""The ``dgeo`` command: the parser and one thin module per command."""

from dgeo_graph.cli.main import main

__all__ = ["main"]
