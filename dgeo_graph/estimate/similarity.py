"""The 7-parameter similarity (Helmert) transform between two point sets, in closed form.

``target ≈ scale · target_from_source @ source + translation`` by least squares over the
points (Umeyama 1991, "Least-squares estimation of transformation parameters between two
point patterns", eqs. 38-42; the same solution as Horn 1987 with scale): the rotation from
the SVD of the cross-covariance, a reflection refused by flipping the sign of the smallest
singular direction, then scale and translation. It brings an SfM model's arbitrary frame
(COLMAP) to the object frame from its image centres and the INS/GNSS positions.

Hand-written (15 lines of numpy): scipy's ``Rotation.align_vectors`` solves the rotation alone
(Kabsch, no scale or translation; the tests compare against it); scikit-image's
``SimilarityTransform`` is not a dependency of this project.

Errors (:class:`~dgeo_graph.errors.DataError`, one line): fewer than 3 points, shapes that
differ, non-finite coordinates, points (of either set) that are coincident or collinear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError

__all__ = ["Similarity", "similarity_from_points", "MIN_POINTS", "COLLINEAR_RATIO"]

#: fewest points of a similarity (3 non-collinear fix its 7 parameters)
MIN_POINTS = 3
#: a point set whose second singular value (of the centred coordinates) is below this
#: fraction of its first is collinear: the rotation about that line is undetermined
COLLINEAR_RATIO = 1e-6


@dataclass(frozen=True)
class Similarity:
    """``target = scale · rotation @ source + translation``; ``rotation`` (3, 3) is
    target_from_source; ``residuals`` (N, 3) = target − the transformed source [target units]."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    residuals: np.ndarray

    def apply(self, source):
        """Source points (..., 3) in the target frame."""
        return self.scale * np.asarray(source, float) @ self.rotation.T + self.translation

    @property
    def residual_norms(self) -> np.ndarray:
        """(N,) length of each point's residual."""
        return np.linalg.norm(self.residuals, axis=-1)

    @property
    def rms(self) -> float:
        """Root mean square of the residual lengths (3-D)."""
        return float(np.sqrt(np.mean(self.residual_norms**2)))

    @property
    def max_residual(self) -> float:
        return float(np.max(self.residual_norms))

    @property
    def worst(self) -> int:
        """Index of the point with the largest residual."""
        return int(np.argmax(self.residual_norms))


def _spread_check(xyz, what: str, ratio: float) -> None:
    s = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
    if not s[0] > 0:
        raise DataError(f"the {what} coincide: a similarity needs {MIN_POINTS} non-collinear positions")
    if s[1] <= ratio * s[0]:
        raise DataError(
            f"the {what} lie on a line (spread across it {s[1] / s[0]:.1e} of the spread along it): a similarity needs {MIN_POINTS} non-collinear positions"
        )


def similarity_from_points(source, target, *, what: str = "positions", collinear_ratio: float = COLLINEAR_RATIO) -> Similarity:
    """The least-squares similarity from ``source`` (N, 3) to ``target`` (N, 3) (module
    docstring); ``what`` names the points in messages."""
    src, tgt = np.asarray(source, float), np.asarray(target, float)
    if src.ndim != 2 or src.shape[1:] != (3,) or src.shape != tgt.shape:
        raise DataError(f"a similarity needs two (N, 3) point sets of one shape, got {src.shape} and {tgt.shape}")
    if len(src) < MIN_POINTS:
        raise DataError(f"a similarity needs at least {MIN_POINTS} non-collinear {what}, got {len(src)}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(tgt))):
        raise DataError(f"non-finite coordinates among the {what}")
    _spread_check(src, f"source {what}", collinear_ratio)
    _spread_check(tgt, f"target {what}", collinear_ratio)
    mu_s, mu_t = src.mean(axis=0), tgt.mean(axis=0)
    xs, xt = src - mu_s, tgt - mu_t
    u, d, vt = np.linalg.svd(xt.T @ xs / len(src))  # cross-covariance Σ_ts (Umeyama eq. 38)
    flip = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # the best orthogonal matrix is a reflection
        flip[2] = -1.0
    rotation = (u * flip) @ vt
    scale = float(np.sum(d * flip) / np.mean(np.sum(xs**2, axis=1)))
    translation = mu_t - scale * rotation @ mu_s
    residuals = tgt - (scale * src @ rotation.T + translation)
    return Similarity(scale, rotation, translation, residuals)
