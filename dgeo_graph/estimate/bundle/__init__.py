"""Vectorised bundle adjustment with the Schur complement (DESIGN.md §4).

* :mod:`.bal` — reader for "Bundle Adjustment in the Large" files;
* :mod:`.so3` — vectorised rotation-vector / quaternion / matrix conversions;
* :mod:`.models` — camera models with analytic Jacobians (BAL/Snavely radial, pinhole pose
  with an optional shared body-to-camera offset) and pose priors;
* :mod:`.schur` — the Levenberg–Marquardt solver on the reduced camera system;
* :mod:`.peers` — the same problems in GTSAM (cost check) and pycolmap/Ceres (reference).
"""
