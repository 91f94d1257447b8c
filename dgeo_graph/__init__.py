"""dgeo-graph: direct georeferencing from GNSS/INS and INS-camera misalignment calibration.

Implements Baeumker & Heimes (2001): the INS -> photogrammetric angle chain and the
closed-form misalignment adjustment, and goes beyond it with a GTSAM factor-graph
calibration. The conventions spec (frames, names, units) is in :mod:`dgeo_graph.geometry.rotations`.
"""

__version__ = "0.1.0"
