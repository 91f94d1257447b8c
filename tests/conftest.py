"""Shared fixtures: the paper's data (Tables 4 and 5) and its origin, defined once in
``dgeo_graph.datasets`` (the origin is read from ``datasets/paper/published.json``)."""

import signal

import pytest

from dgeo_graph.datasets import DATA_DIR, PAPER_CRS, PAPER_DIR, PAPER_ORIGIN

# A shell starts a background job ("pytest &" in a script) with SIGINT ignored, and Python
# keeps it so: the tests of Ctrl-C (in this process and in the commands they start, which
# inherit the disposition) would see none. They test the default, a terminal's Ctrl-C.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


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


def run_under_pty(argv, cwd, timeout: float = 60, program=("-m", "dgeo_graph")):
    """``python -m dgeo_graph ARGV`` (``program``: what follows ``python`` instead, e.g. a
    script's path) with stderr on a pseudo-terminal and stdout on a pipe: (exit status,
    stdout, what the terminal showed)."""
    import os
    import pty
    import select
    import subprocess
    import sys

    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, *program, *argv], stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, cwd=cwd)
    os.close(slave)
    shown = b""
    while True:
        ready, _, _ = select.select([master], [], [], timeout)
        if not ready:
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal (EIO)
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    stdout = proc.stdout.read().decode()
    proc.wait(timeout=timeout)
    return proc.returncode, stdout, shown.decode(errors="replace")


@pytest.fixture
def under_pty():
    """:func:`run_under_pty`, for tests of what a terminal shows."""
    return run_under_pty
