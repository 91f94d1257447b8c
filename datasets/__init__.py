"""Shipped data and simulators (installed as ``dgeo_graph.datasets``).

``PAPER_DIR`` holds the paper's Tables 4 and 5 (``published.json``: its printed results);
``PAPER_ORIGIN`` is the paper's point 0, the origin of its lab's tangent plane, as
(easting, northing, height) in DHDN / Gauss-Krueger zone 2 (EPSG:31466), read from there.
"""

import json
from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent
PAPER_DIR = DATA_DIR / "paper"
PAPER_CRS = "EPSG:31466"
PAPER_ORIGIN = tuple(float(json.loads((PAPER_DIR / "published.json").read_text())["origin"][k]) for k in ("easting", "northing", "height"))
