"""Shared fixtures: the paper's data (Tables 4 and 5) and its origin, defined once in
``dgeo_graph.datasets`` (the origin is read from ``datasets/paper/published.json``)."""

import pytest

from dgeo_graph.datasets import DATA_DIR, PAPER_CRS, PAPER_DIR, PAPER_ORIGIN


@pytest.fixture
def paper_dir():
    """The folder of the paper's tables (``table4_ins.csv``, ``table5_photo.csv``, ``project.toml``)."""
    return PAPER_DIR


@pytest.fixture
def paper_origin():
    """The paper's point 0 (easting, northing, height) in EPSG:31466."""
    return PAPER_ORIGIN


@pytest.fixture
def paper_crs():
    return PAPER_CRS


@pytest.fixture
def lab_demo_dir():
    """The shipped simulated lab project (``project.toml``, ``truth.json``)."""
    return DATA_DIR / "lab_demo"
