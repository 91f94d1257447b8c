"""The bundle adjustment problems the solver takes as read from files (the readers live in
:mod:`dgeo_graph.io`): a BAL problem ("Bundle Adjustment in the Large").

BAL camera model (camera looking down its −z axis)::

    P = R(w)·X + t,   p = −P.xy / P.z,   pixel = f·(1 + k1·|p|² + k2·|p|⁴)·p
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BalProblem"]


@dataclass(frozen=True, eq=False)
class BalProblem:
    """A BAL problem as read from the file (arrays are read-only).

    camera_index, point_index: (N,) int32 — the observing camera and observed point.
    observed: (N, 2) float64 pixels as in the file.
    rotation_vectors: (C, 3) Rodrigues vectors of cam_from_world (rad).
    translations: (C, 3) cam_from_world translations.
    intrinsics: (C, 3) f (px), k1, k2.
    points: (P, 3) world points.
    """

    camera_index: np.ndarray
    point_index: np.ndarray
    observed: np.ndarray
    rotation_vectors: np.ndarray
    translations: np.ndarray
    intrinsics: np.ndarray
    points: np.ndarray
    path: str = ""

    @property
    def num_cameras(self) -> int:
        return int(self.rotation_vectors.shape[0])

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def num_observations(self) -> int:
        return int(self.observed.shape[0])

    def camera_parameters(self) -> np.ndarray:
        """(C, 9) blocks [w, t, f, k1, k2] in the file's order (a new writable array)."""
        return np.hstack([self.rotation_vectors, self.translations, self.intrinsics])
