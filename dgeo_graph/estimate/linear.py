"""The paper's closed-form misalignment adjustment (paper §5, eq. 5), vectorised.

For each photo i the nine elements of B_i - D_i are treated as observations of the first-
order model B_i = M(e) D_i (:mod:`dgeo_graph.georef.chain`): l_i = vec(B_i - D_i) (row-major,
b11 - d11, b12 - d12, ..., b33 - d33), A_i as printed in the paper, and
x = (sum A_i^T A_i)^-1 sum A_i^T l_i. Because M(e) - I = -[e]x, column c of B_i - D_i is
[d_c]x e with d_c column c of D_i, which is how A_i is built here (and equals the
paper's printed A_i row for row).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.geometry.rotations import skew


@dataclass(frozen=True)
class LinearAdjustment:
    """The least-squares solution of paper eq. (5).

    ``misalignment`` e [rad] (3,); ``cofactor`` Q_xx = N^-1 (3, 3); ``s0`` the standard
    deviation of unit weight from the residuals v = A x - l (dimensionless, matrix-element
    units); ``covariance`` = s0^2 Q_xx [rad^2]; ``element_residuals`` v (N, 9);
    ``redundancy`` 3N - 3.

    The redundancy is 3N - 3, not 9N - 3: B_i and D_i are rotations, so to first order
    B_i D_i^T - M(e) is skew-symmetric and the nine element equations of a photo carry only
    three independent errors (l_i = A_i (e + eps_i) with eps_i the photo's rotation error).
    Counting nine made s0^2, and the covariance, 3 times too small. Since A_i^T A_i = 2 I for
    a rotation D_i, Q_xx = I / (2N): the covariance is the same for e_x, e_y, e_z, the mean of
    the three true variances (the axes' errors are not told apart; the nonlinear estimator
    weights by the sensors' sigmas and does).
    """

    misalignment: np.ndarray
    cofactor: np.ndarray
    s0: float
    element_residuals: np.ndarray
    redundancy: int

    @property
    def covariance(self) -> np.ndarray:
        return self.s0**2 * self.cofactor

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))


def design_matrices(body_from_object):
    """A_i of paper eq. (5) for D_i (N, 3, 3) -> (N, 9, 3); row r*3 + c is skew(D[:, c])[r]."""
    d = np.asarray(body_from_object, dtype=float)
    columns = np.swapaxes(d, -1, -2)  # (N, 3 columns, 3)
    s = skew(columns)  # (N, c, r, 3)
    return np.swapaxes(s, -3, -2).reshape(d.shape[:-2] + (9, 3))


def observations(camera_body_from_object, body_from_object):
    """l_i = vec(B_i - D_i), row-major; (N, 3, 3) x 2 -> (N, 9)."""
    b = np.asarray(camera_body_from_object, dtype=float)
    d = np.asarray(body_from_object, dtype=float)
    return (b - d).reshape(b.shape[:-2] + (9,))


def adjust(camera_body_from_object, body_from_object) -> LinearAdjustment:
    """Solve paper eq. (5) for e from B_i (photogrammetric) and D_i (INS), (N, 3, 3) each."""
    a = design_matrices(body_from_object)
    l = observations(camera_body_from_object, body_from_object)
    n = a.shape[0]
    if n < 1:
        raise ValueError("the linear adjustment needs at least one photo")
    normal = np.einsum("nki,nkj->ij", a, a)
    rhs = np.einsum("nki,nk->i", a, l)
    cond = np.linalg.cond(normal)
    if not np.isfinite(cond) or cond > 1e12:
        raise np.linalg.LinAlgError(f"the normal equations are singular (condition number {cond:.3g})")
    cofactor = np.linalg.inv(normal)
    x = cofactor @ rhs
    v = np.einsum("nkj,j->nk", a, x) - l
    redundancy = 3 * n - 3  # three independent errors per photo (see LinearAdjustment)
    s0 = float(np.sqrt(np.sum(v * v) / redundancy)) if redundancy > 0 else float("nan")
    return LinearAdjustment(misalignment=x, cofactor=cofactor, s0=s0, element_residuals=v, redundancy=redundancy)
