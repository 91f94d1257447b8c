"""The integrated bundle's blocks for the Schur solver: INS attitude and GNSS position priors on
the body pose, image observations of fixed points, and a rig model with whitened observations,
control-point priors and a selectable global block.

Conventions of :mod:`.models`: a camera block is body_from_world [w, t] (rotation on the left,
R ← Exp(δ)·R), the global block [b, l] (b = Log(cam_from_body), l the lever arm in the body
frame), P = R(b)·(R·X + t − l). The INS/GNSS reference point is the body origin,
X_ref = −Rᵀ·t; the projection centre is X_ref + Rᵀ·l.

Prior blocks follow the solver's interface: ``linearize(cameras, globals_) -> (camera_index,
r (M, m), J_camera (M, m, 6) | None, J_global (M, m, dg) | None)`` and ``residuals``.
"""

from __future__ import annotations

import numpy as np

from . import so3
from .models import PinholePoseModel, left_jacobian_inverse
from .selfcal import FULL_GLOBALS, CalibratedRigModel

__all__ = ["AttitudePrior", "PositionPrior", "FixedPointObservations", "IntegratedModel"]


class AttitudePrior:
    """INS attitude of the body: r = L·Log(R·R₀ᵀ), R = body_from_world, R₀ the measured one.

    ``sqrt_information`` (M, 3, 3) is L with LᵀL = Σ⁻¹ and Σ the covariance of the left
    tangent δ of R (R = Exp(δ)·R₀): for INS angle errors d, body_from_world(a + d) =
    Exp(−J(a)·d)·body_from_world(a) with J = nav_from_body_tangent_from_angles, so
    Σ = J·S·Jᵀ (the sign drops out).
    """

    def __init__(self, camera_index, body_from_world, sqrt_information):
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self._inverse = so3.quaternion_from_vector(-so3.vector_from_matrix(np.asarray(body_from_world, float)))
        self.sqrt_information = np.asarray(sqrt_information, dtype=np.float64)

    def _error(self, cameras):
        q = so3.quaternion_from_vector(cameras[self.camera_index, :3])
        return so3.vector_from_quaternion(so3.quaternion_multiply(q, self._inverse))

    def residuals(self, cameras, globals_):
        """Whitened residuals (M, 3)."""
        return np.einsum("mij,mj->mi", self.sqrt_information, self._error(cameras))

    def linearize(self, cameras, globals_):
        """(camera_index, r (M, 3), J_camera (M, 3, dc), None)."""
        error = self._error(cameras)
        jac = np.zeros((len(error), 3, cameras.shape[1]))
        jac[:, :, :3] = left_jacobian_inverse(error)
        return self.camera_index, np.einsum("mij,mj->mi", self.sqrt_information, error), self.sqrt_information @ jac, None


class PositionPrior:
    """GNSS position of the reference point (body origin): r = L·(−Rᵀ·t − X_ref).

    d(−Rᵀt)/dδ = −Rᵀ·[t]× (left rotation perturbation), d/dt = −Rᵀ. The lever arm is not in
    this block: it sits between body origin and camera in the projection model.
    """

    def __init__(self, camera_index, reference_world, sqrt_information):
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self.reference = np.asarray(reference_world, dtype=np.float64)
        self.sqrt_information = np.asarray(sqrt_information, dtype=np.float64)

    def _parts(self, cameras):
        cams = cameras[self.camera_index]
        rt = np.swapaxes(so3.matrix_from_vector(cams[:, :3]), 1, 2)
        return rt, cams[:, 3:6], -np.einsum("mij,mj->mi", rt, cams[:, 3:6]) - self.reference

    def residuals(self, cameras, globals_):
        """Whitened residuals (M, 3)."""
        return np.einsum("mij,mj->mi", self.sqrt_information, self._parts(cameras)[2])

    def linearize(self, cameras, globals_):
        """(camera_index, r (M, 3), J_camera (M, 3, dc), None)."""
        rt, t, error = self._parts(cameras)
        jac = np.zeros((len(error), 3, cameras.shape[1]))
        jac[:, :, :3] = -rt @ so3.skew(t)
        jac[:, :, 3:6] = -rt
        return self.camera_index, np.einsum("mij,mj->mi", self.sqrt_information, error), self.sqrt_information @ jac, None


class IntegratedModel:
    """:class:`PinholePoseModel` (rig) with whitened observations, control-point priors as
    pseudo-observations, and only the free part of [b, l] as the solver's global block.

    Rows (in the solver's order, sorted by camera; the solver must be given exactly these
    ``camera_index`` / ``point_index`` arrays): image observations whitened by
    ``sqrt_information`` (N, 2, 2) (pixel residual v -> L·v), then ``pseudo`` rows, each
    holding two (or one and a zero) rows of a point prior L_X·(X − X₀): their camera
    Jacobian is zero (they are assigned to a camera that sees the point only so that the
    solver's structure is unchanged). ``free``: indices into [b0, b1, b2, l0, l1, l2] that
    are variables ({0,1,2}, {3,4,5}, all or none); the others are held at ``fixed_globals``
    by leaving them out of the parameters. With ``fixed_globals`` of
    :data:`.selfcal.FULL_GLOBALS` entries ([b, l] and the camera's intrinsics: self-calibration)
    the base model is :class:`.selfcal.CalibratedRigModel` (distorted pixels, the intrinsics
    from the global block; ``intrinsics`` unused) and ``free`` may hold intrinsic indices too.
    A given ``base`` (a camera rig's :class:`.rig.RigModel`) replaces that choice.
    ``n_extra`` further global entries after the free ones (a GNSS bias, :mod:`.gnss_bias`):
    the image rows do not depend on them (zero columns), they are retracted by addition.
    """

    camera_dim = 6

    def __init__(self, intrinsics, camera_index, point_index, sqrt_information, pseudo, fixed_globals, free, base=None, n_extra: int = 0):
        self.fixed_globals = np.asarray(fixed_globals, dtype=np.float64)
        if base is None:
            base = CalibratedRigModel() if len(self.fixed_globals) == FULL_GLOBALS else PinholePoseModel(intrinsics, rig=True)
        self.base = base
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self.point_index = np.asarray(point_index, dtype=np.int64)
        self.sqrt_information = np.asarray(sqrt_information, dtype=np.float64)  # (N, 2, 2); pseudo rows ignored
        self.pseudo = np.asarray(pseudo, dtype=bool)  # (N,)
        self.pseudo_index = np.flatnonzero(self.pseudo)
        # L_X rows (K, 2, 3) and L_X rows · X₀ (K, 2) of the K pseudo rows, in the order of
        # pseudo_index (only theirs: (N, 2, 3) of mostly zeros were 5 % of the statistics' peak)
        self.pseudo_rows = np.zeros((len(self.pseudo_index), 2, 3))
        self.pseudo_target = np.zeros((len(self.pseudo_index), 2))
        self.free = np.asarray(sorted(free), dtype=np.int64)
        self.n_free = len(self.free)
        self.n_extra = int(n_extra)
        self.global_dim = self.n_free + self.n_extra

    @property
    def sqrt_information(self) -> np.ndarray:
        """L (N, 2, 2) of the image rows (setting it also refreshes the row-wise copies)."""
        return self._sqrt_information

    @sqrt_information.setter
    def sqrt_information(self, value):
        self._sqrt_information = np.asarray(value, dtype=np.float64)
        w = self._sqrt_information
        # contiguous (N,) rows; the off-diagonal ones are None for a pinhole camera (L diagonal)
        self._diagonal = not (np.any(w[:, 0, 1]) or np.any(w[:, 1, 0]))
        self._w = [[None if i != j and self._diagonal else np.ascontiguousarray(w[:, i, j]) for j in range(2)] for i in range(2)]

    def _whiten(self, rows, span=None):
        """L·rows for rows (2, ..., n), in place (callers pass fresh arrays), of the observations
        ``span`` = (start, end) (default all): rows 0 and 1 mixed per observation (element-wise;
        an einsum over (N, 2, 2) × (2, k, N) was 10× slower at 480 000 observations, new
        stacked arrays 3× slower than in place)."""
        s, e = (0, None) if span is None else span
        (w00, w01), (w10, w11) = ((None if w is None else w[s:e] for w in pair) for pair in self._w)
        if self._diagonal:
            rows[0] *= w00
            rows[1] *= w11
            return rows
        first = rows[0].copy()
        rows[0] *= w00
        rows[0] += rows[1] * w01
        rows[1] *= w11
        rows[1] += first * w10
        return rows

    def full_globals(self, globals_) -> np.ndarray:
        """[b, l] (6,) (and the intrinsics when self-calibrating) from the free part."""
        full = self.fixed_globals.copy()
        full[self.free] = np.asarray(globals_, dtype=np.float64)[: self.n_free]
        return full

    def _pad(self, jg):
        """J_global (2, n_free, N) with the extra entries' zero columns after it."""
        if not self.n_extra:
            return jg
        return np.concatenate([jg, np.zeros((jg.shape[0], self.n_extra, jg.shape[2]))], axis=1)

    @property
    def chunkable(self) -> bool:
        """Chunk by chunk of observations where the base model allows it; the solver then
        passes each chunk's ``rows`` (this model's rows are per observation)."""
        return bool(getattr(self.base, "chunkable", False))

    chunk_rows = True  # project / linearize take rows=(start, end) of a chunk (:mod:`._observations`)

    @property
    def camera_rotations(self):
        """The base model's rotation table maker (see :mod:`.models`), or None."""
        return getattr(self.base, "camera_rotations", None)

    def _check(self, camera_index, point_index, rows=None):
        """The observations' span (start, end) in the model's rows: all of them, or ``rows``."""
        s, e = (0, len(self.camera_index)) if rows is None else (int(rows[0]), int(rows[1]))
        mine, points = self.camera_index[s:e], self.point_index[s:e]
        if not (camera_index is self.camera_index or np.array_equal(camera_index, mine)) or not np.array_equal(point_index, points):
            raise ValueError("IntegratedModel: the observations must be passed in the model's order")
        return s, e

    def _pseudo_in(self, span):
        """(the pseudo rows inside ``span`` as slots of :attr:`pseudo_index`, the same rows
        relative to the span's start)."""
        s, e = span
        k0, k1 = int(np.searchsorted(self.pseudo_index, s)), int(np.searchsorted(self.pseudo_index, e))
        return slice(k0, k1), self.pseudo_index[k0:k1] - s

    def observed(self, pixels) -> np.ndarray:
        """The solver's 'observed' rows (N, 2): whitened pixels, pseudo targets where pseudo."""
        out = self._whiten(np.array(pixels, dtype=float).T).T.copy()
        out[self.pseudo_index] = self.pseudo_target
        return out

    def _pseudo_values(self, points, point_index, p, local):
        """L_X·X of the pseudo rows ``p`` (slots of :attr:`pseudo_index`; ``local`` their places in ``point_index``)."""
        x = points[point_index[local]]
        return np.einsum("nij,nj->in", self.pseudo_rows[p], x)

    @staticmethod
    def _base_options(rotations):
        return {} if rotations is None else {"rotations": rotations}

    def project(self, cameras, points, globals_, camera_index, point_index, rotations=None, rows=None):
        """Whitened predictions (2, n) and depths (n,) of all the observations or of ``rows``
        (start, end); ``rotations``: the base model's rotation table (see :mod:`.models`)."""
        span = self._check(camera_index, point_index, rows)
        pixels, depth = self.base.project(cameras, points, self.full_globals(globals_), camera_index, point_index, **self._base_options(rotations))
        out = self._whiten(pixels, span)
        p, local = self._pseudo_in(span)
        if local.size:
            out[:, local] = self._pseudo_values(points, point_index, p, local)
        return out, depth

    def linearize(self, cameras, points, globals_, camera_index, point_index, rotations=None, rows=None):
        """Whitened predictions and Jacobians (2, 6, n), (2, 3, n), (2, dg, n) | None of all the
        observations or of ``rows`` (start, end)."""
        span = self._check(camera_index, point_index, rows)
        pixels, depth, jc, jp, jg = self.base.linearize(
            cameras, points, self.full_globals(globals_), camera_index, point_index, **self._base_options(rotations)
        )
        out, jc, jp = self._whiten(pixels, span), self._whiten(jc, span), self._whiten(jp, span)
        jg = self._pad(self._whiten(jg[:, self.free], span)) if self.global_dim else None
        p, local = self._pseudo_in(span)
        if local.size:
            out[:, local] = self._pseudo_values(points, point_index, p, local)
            jc[:, :, local] = 0.0
            jp[:, :, local] = self.pseudo_rows[p].transpose(1, 2, 0)
            if jg is not None:
                jg[:, :, local] = 0.0
        return out, depth, jc, jp, jg

    def global_from_camera(self, cameras, globals_):
        """M_c (C, 6, dg) of the free globals (see :mod:`.models`; whitening and the zero
        pseudo rows keep J_global = J_camera·M_c), or None (an intrinsic free, or no map)."""
        full = getattr(self.base, "global_from_camera", None)
        if full is None or not self.global_dim or np.any(self.free >= 6):
            return None
        m = full(cameras, self.full_globals(globals_))[:, :, self.free]
        return np.concatenate([m, np.zeros((m.shape[0], m.shape[1], self.n_extra))], axis=2) if self.n_extra else m

    def retract_cameras(self, cameras, delta):
        """Cameras moved by delta (C, 6): rotation on the left, translation added."""
        return self.base.retract_cameras(cameras, delta)

    def retract_globals(self, globals_, delta):
        """The free globals moved by delta (dg,), the rotation b on the left."""
        if not self.global_dim:
            return globals_
        delta = np.asarray(delta, dtype=np.float64)
        full_delta = np.zeros(len(self.fixed_globals))
        full_delta[self.free] = delta[: self.n_free]
        moved = self.base.retract_globals(self.full_globals(globals_), full_delta)[self.free]
        if not self.n_extra:
            return moved
        return np.concatenate([moved, np.asarray(globals_, dtype=np.float64)[self.n_free :] + delta[self.n_free :]])


class FixedPointObservations:
    """Image observations of fixed (sigma 0) control points as a prior block: the point is
    no variable, r = L·(π(camera, [b, l], X) − u), rows (M, 2). ``base``: the projection of
    these rows (default the model's; a rig's :class:`.rig.RigModel` knows the camera of each row)."""

    def __init__(self, model: IntegratedModel, camera_index, points, pixels, sqrt_information, base=None):
        self.model = model
        self.base = model.base if base is None else base
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self.points = np.asarray(points, dtype=np.float64)
        self.pixels = np.asarray(pixels, dtype=np.float64)
        self.sqrt_information = np.asarray(sqrt_information, dtype=np.float64)
        self._point_index = np.arange(len(self.points))

    def raw_residuals(self, cameras, globals_):
        """Unwhitened pixel residuals (M, 2) and depths (M,)."""
        pixels, depth = self.base.project(cameras, self.points, self.model.full_globals(globals_), self.camera_index, self._point_index)
        return pixels.T - self.pixels, depth

    def residuals(self, cameras, globals_):
        """Whitened residuals (M, 2)."""
        return np.einsum("mij,mj->mi", self.sqrt_information, self.raw_residuals(cameras, globals_)[0])

    def linearize(self, cameras, globals_):
        """(camera_index, r (M, 2), J_camera (M, 2, 6), J_global (M, 2, dg) | None)."""
        m = self.model
        pixels, _, jc, _, jg = self.base.linearize(cameras, self.points, m.full_globals(globals_), self.camera_index, self._point_index)
        w = self.sqrt_information
        r = np.einsum("mij,mj->mi", w, pixels.T - self.pixels)
        j_camera = w @ jc.transpose(2, 0, 1)
        j_global = w @ m._pad(jg[:, m.free]).transpose(2, 0, 1) if m.global_dim else None
        return self.camera_index, r, j_camera, j_global
