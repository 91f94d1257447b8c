"""The integrated bundle's normal system at a solution: determinacy, covariances, redundancy.

With the whitened Jacobian J = [J_r | J_p] (J_r: reduced columns [cameras, free globals],
J_p: points) the normal matrix is N = JᵀJ. The points are eliminated in closed form:
V = J_pᵀJ_p (block-diagonal 3×3), B = J_pᵀJ_r, the reduced system S = J_rᵀJ_r − BᵀV⁻¹B
(sparse), built as the LM builds it (:meth:`.reduced.ReducedStructure.eliminate`, undamped,
unscaled). Then (Schur structure, no inverse of N):

* Q_gg = (S⁻¹)_gg: ``dg`` sparse solves with S (a-priori covariance of the free globals);
* per observation j of point p: with the reduced row a_j = J_r,j − E_j·V_p⁻¹·B_p the hat
  block is H_j = a_j·Q_rr·a_jᵀ + E_j·V_p⁻¹·E_jᵀ (the point's covariance V_p⁻¹ + G·Q_rr·Gᵀ and
  its cross terms −G·Q_rr, G = V⁻¹B, enter through a_j), and Q_vv·P = I − H_j in the
  whitened rows (whitened rows are the pixel components when L = diag(1/σ)·J_d). Up to
  :data:`EIGEN_LIMIT` variables from Q_rr dense and the sparse J_r, J_p and G, point by
  point; above, from the blocks of Q_rr on the pattern of S's Cholesky factor (selected
  inversion, :mod:`.selinv`) by :mod:`.redundancy`'s vectorised formulas, which also give
  the photos' and points' covariances (:meth:`NormalSystem.covariances`).

Determinacy: D·S·D (D = diag(J_rᵀJ_r)^-½, the scale before elimination) is factored; a relative eigenvalue
below :data:`RANK_TOLERANCE` (or a failed factorisation) is an undetermined direction and
its largest components name the variables.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse
import scipy.sparse.linalg

from dgeo_graph.errors import EstimationError
from dgeo_graph.estimate.bundle.reduced import Bordered, BorderedFactor, Cholesky3, GlobalMap, ReducedStructure, factor_symmetric, point_sums
from dgeo_graph.estimate.bundle.redundancy import InverseBlocks, hat_and_point_blocks, prior_hat_blocks
from dgeo_graph.estimate.bundle.selinv import SelectedInverse

#: smallest relative eigenvalue of the correlation-form normal matrix taken as determined
RANK_TOLERANCE = 1e-10
#: largest reduced system whose determinacy is checked by a full eigen-decomposition (it names
#: the undetermined combination); larger ones by the pivots of a sparse LU
EIGEN_LIMIT = 1200

_PAIRS3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # unique entries of a symmetric 3×3


def _row_matrix(rows_jac, cols, n_cols):
    """Sparse matrix of row blocks: rows_jac (M, m, q) at columns cols (M, q) -> (M·m, n_cols)."""
    m_, m, q = rows_jac.shape
    rows = np.repeat(np.arange(m_ * m).reshape(m_, m), q, axis=1).reshape(m_, m, q)
    col = np.broadcast_to(cols[:, None, :], (m_, m, q))
    return scipy.sparse.csr_matrix((rows_jac.ravel(), (rows.ravel(), col.ravel())), shape=(m_ * m, n_cols))


def _unscaled(s, u):
    """diag(u)·S·diag(u) of a CSC or :class:`~.reduced.Bordered` S (a new matrix)."""
    if np.all(u == 1.0):
        return s
    if isinstance(s, Bordered):
        nc = s.a.shape[0]
        return Bordered(_unscaled(s.a, u[:nc]), s.border * u[:, None] * u[None, nc:])
    out = s.copy()
    out.data *= u[s.indices] * np.repeat(u, np.diff(s.indptr))
    return out


def _symmetric3(ee):
    """(P, 3, 3) symmetric blocks from the unique entries (6, P)."""
    v = np.empty((ee.shape[1], 3, 3))
    for k, (a, b) in enumerate(_PAIRS3):
        v[:, a, b] = v[:, b, a] = ee[k]
    return v


class NormalSystem:
    """The normal system of one linearisation (see the module docstring).

    ``residuals``: the image rows (2N) of the model, then the prior blocks; ``prior_slices``:
    [(row start, count, rows per entry)] of the prior blocks stacked after them in J_r.
    ``linearization``: the LM's last one (:class:`.schur.FinalLinearization`) at these values
    and weights, reused when its observations are the model's (no second linearisation,
    structure or pattern); S is built in its Jacobi-scaled coordinates and unscaled.
    """

    def __init__(self, model, observed, cameras, points, globals_, priors, linearization=None):
        c, p, dg, dc = len(cameras), len(points), model.global_dim, model.camera_dim
        self.num_cameras, self.num_points, self.dg, self.dc = c, p, dg, dc
        self.size = dc * c + dg
        self.camera_index, self.point_index = model.camera_index, model.point_index
        self._values, self._jacobians, self._sparse = (model, cameras, points, globals_), None, None
        if linearization is not None and linearization.matches(self.camera_index, self.point_index):
            self._from_linearization(linearization)
        else:
            self._from_model(observed, priors)
        self._normal = self.structure.normal(self._fc, self._fg)
        full = self.structure.reduced_vector(np.diagonal(self._normal.cc, axis1=1, axis2=2), np.diagonal(self._normal.gg))
        self.prior_slices, residuals, start = [], [self.residuals_obs.ravel()], 2 * len(self.camera_index)
        for r, jac, cols in self.prior_blocks:
            np.add.at(full, cols, np.einsum("mki,mki->mi", jac, jac))
            self.prior_slices.append((start, r.size, r.shape[1]))
            residuals.append(r.ravel())
            start += r.size
        self.full = full / self._scale**2  # diag(J_rᵀJ_r), unscaled
        self.residuals = np.concatenate(residuals)
        e = self._e
        self._ee = point_sums(self.structure.point_index, np.stack([e[0, a] * e[0, b] + e[1, a] * e[1, b] for a, b in _PAIRS3]), p)  # (6, P)

    def _from_model(self, observed, priors):
        """Linearise the model and the priors (unscaled)."""
        model, cameras, points, globals_ = self._values
        pred, _, jc, jp, jg = self._linearize()
        self.residuals_obs = (pred - observed).T  # (N, 2)
        order = np.argsort(self.camera_index, kind="stable")  # the structure wants them by camera
        st = self.structure = ReducedStructure(self.camera_index[order], self.point_index[order], self.num_cameras, self.num_points, self.dc, self.dg, "sparse")
        self._fc = np.ascontiguousarray(jc.transpose(2, 0, 1)[order])
        m = getattr(model, "global_from_camera", lambda *a: None)(cameras, globals_) if self.dg else None
        self._fg = GlobalMap(m[st.observed_cameras]) if m is not None else (np.ascontiguousarray(jg.transpose(2, 0, 1)[order]) if self.dg else None)
        self._e = np.ascontiguousarray(jp[:, :, order])
        self._scale, self._point_scale, self._order = np.ones(self.size), np.ones((3, self.num_points)), order
        self.prior_blocks = []
        for prior in priors:
            cams, r, jcam, jglob = prior.linearize(cameras, globals_)
            parts, cols = [], []
            if cams is not None:
                parts.append(jcam)
                cols.append(st.camera_columns(np.asarray(cams, dtype=np.int64)))
            if jglob is not None:
                parts.append(jglob)
                cols.append(np.broadcast_to(st.global_columns, (len(r), self.dg)))
            self.prior_blocks.append((r, np.concatenate(parts, axis=2), np.hstack(cols)))
        self._prior_pattern = True

    def _from_linearization(self, lin):
        """The LM's scaled blocks, structure and prior rows (its extra pattern is the priors')."""
        self.structure, self._fc, self._fg, self._e = lin.structure, lin.fc, lin.fg, lin.e
        self.residuals_obs = np.ascontiguousarray(lin.residuals.T)
        self._scale, self._order = lin.scale, np.arange(len(lin.order))
        self._point_scale = lin.point_scale if lin.point_scale is not None else np.ones((3, self.num_points))
        self.prior_blocks = [(r, jac, cols) for cols, r, jac in lin.priors]
        self._prior_pattern = False

    def _linearize(self):
        model, cameras, points, globals_ = self._values
        out = model.linearize(cameras, points, globals_, model.camera_index, model.point_index)
        self._jacobians = out[2:]
        return out

    # ---- the sparse Jacobians (only for the hat blocks and tests) -----------------------------
    def _sparse_jacobians(self):
        """(J_r, J_p) as sparse matrices, rows as :attr:`residuals` (unscaled)."""
        if self._sparse is None:
            jc, jp, jg = self._jacobians if self._jacobians is not None else self._linearize()[2:]
            n, c, dc, dg = jc.shape[2], self.num_cameras, self.dc, self.dg
            f, cols = jc.transpose(2, 0, 1), self.structure.camera_columns(self.camera_index)
            if dg:
                f = np.concatenate([f, jg.transpose(2, 0, 1)], axis=2)
                cols = np.hstack([cols, np.broadcast_to(dc * c + np.arange(dg), (n, dg))])
            blocks = [_row_matrix(f, cols, self.size)] + [_row_matrix(jac / self._scale[pc][:, None, :], pc, self.size) for _, jac, pc in self.prior_blocks]
            j_r = scipy.sparse.vstack(blocks).tocsr()
            e = jp.transpose(2, 0, 1)  # (N, 2, 3)
            rows = np.repeat(np.arange(2 * n).reshape(n, 2), 3, axis=1).reshape(n, 2, 3)
            pcol = np.broadcast_to(self.point_index[:, None, None] * 3 + np.arange(3)[None, None, :], (n, 2, 3))
            j_p = scipy.sparse.csr_matrix((e.ravel(), (rows.ravel(), pcol.ravel())), shape=(j_r.shape[0], 3 * self.num_points))
            self._sparse = (j_r, j_p)
        return self._sparse

    @property
    def j_r(self):
        return self._sparse_jacobians()[0]

    @property
    def j_p(self):
        return self._sparse_jacobians()[1]

    @property
    def v_inv(self):
        """V_p⁻¹ (P, 3, 3), unscaled."""
        jp = (self._jacobians if self._jacobians is not None else self._linearize()[2:])[1]
        ee = point_sums(self.point_index, np.stack([jp[0, a] * jp[0, b] + jp[1, a] * jp[1, b] for a, b in _PAIRS3]), self.num_points)
        return np.linalg.inv(_symmetric3(ee))

    # ---- determinacy --------------------------------------------------------------------
    def check_points(self, point_names):
        """EstimationError naming a point whose 3×3 block is not positive definite."""
        ee = self._ee
        diag = np.maximum(ee[[0, 3, 5]], 1e-300)
        scale = 1.0 / np.sqrt(diag)
        c01, c02, c12 = ee[1] * scale[0] * scale[1], ee[2] * scale[0] * scale[2], ee[4] * scale[1] * scale[2]
        # correlation form (unit diagonal): λmax ≤ 3 and λmin ≥ det/9, so det > 27·tol is determined;
        # the eigenvalues only of the others
        det = 1.0 + 2.0 * c01 * c02 * c12 - c01 * c01 - c02 * c02 - c12 * c12
        doubtful = np.flatnonzero(~(det > 27.0 * RANK_TOLERANCE))
        v = _symmetric3(ee[:, doubtful])
        eig = np.linalg.eigvalsh(v * scale.T[doubtful][:, :, None] * scale.T[doubtful][:, None, :])
        bad = doubtful[eig[:, 0] < RANK_TOLERANCE * np.maximum(eig[:, 2], 1e-300)]
        if bad.size:
            raise EstimationError(f"point {point_names[bad[0]]} is not determined by its observations ({len(bad)} point(s) in all)")

    def reduced(self, bordered: bool = False):
        """S by the LM's elimination without damping (sparse CSC, or with ``bordered`` a
        :class:`~.reduced.Bordered`); needs :meth:`check_points` first."""
        st, ee = self.structure, self._ee
        v = Cholesky3(ee[0], ee[1], ee[2], ee[3], ee[4], ee[5])
        if not v.ok:
            raise EstimationError("the normal matrix is singular: a point is not determined by its observations")
        ztz, pairs, _ = st.eliminate(v, self._e, self._fc, self._fg)
        if self._prior_pattern and self.prior_blocks:
            st.set_extra(
                np.concatenate([np.repeat(cols, cols.shape[1], axis=1).ravel() for _, _, cols in self.prior_blocks]),
                np.concatenate([np.tile(cols, (1, cols.shape[1])).ravel() for _, _, cols in self.prior_blocks]),
            )
        values = np.concatenate([np.einsum("mki,mkj->mij", jac, jac).ravel() for _, jac, _ in self.prior_blocks]) if self.prior_blocks else None
        s = st.assemble(self._normal - ztz, pairs, np.zeros(self.size), values, bordered=bordered)
        st.release_buffers()  # the elimination's work arrays are not needed by the statistics that follow
        if isinstance(s, np.ndarray):  # the LM's structure of a small block is dense
            nc = self.size - self.dg
            s = Bordered(scipy.sparse.csc_matrix(s[:nc, :nc]), s[:, nc:].copy()) if bordered and self.dg else scipy.sparse.csc_matrix(s)
        self.s = _unscaled(s, 1.0 / self._scale)
        return self.s

    def check_determinacy(self, variable_name):
        """Factor the correlation form of S; EstimationError naming the undetermined variables.

        ``variable_name(column) -> str`` names a reduced column. Up to :data:`EIGEN_LIMIT`
        variables by the eigenvalues of D·S·D; above, by its factorisation: with a global
        block bordered (:class:`~.reduced.BorderedFactor`: SuperLU of the camera block, the
        globals' Schur complement G, whose inverse is their correlation-form covariance),
        else SuperLU of the whole."""
        # scaled by the diagonal of J_rᵀJ_r (before the points' elimination): an undetermined
        # direction of S is a cancellation down to rounding there, which diag(S) would blow up
        full = self.full
        d = 1.0 / np.sqrt(np.maximum(full, 1e-300))
        zero = np.flatnonzero(full <= 0)
        if zero.size:
            raise EstimationError(f"{variable_name(zero[0])} is not determined (no observation constrains it)")
        self._d, self._dense_scaled, self._statistics, self._covariances = d, None, None, None
        singular = "the normal matrix is singular: some photo poses, points or the calibration are not determined by the observations"
        if self.size > EIGEN_LIMIT and self.dg:
            s = self.reduced(bordered=True)
            nc = self.size - self.dg
            a = s.a.copy()
            a.data *= d[a.indices] * np.repeat(d[:nc], np.diff(a.indptr))  # D·A·D of the CSC A
            self._selected = SelectedInverse(a, self.dc)  # its factor serves the determinacy, the solves and the statistics
            self._lu = BorderedFactor(Bordered(a, s.border * d[:, None] * d[None, nc:]), factor=self._selected if self._selected.ok else None)
            if not self._selected.ok or self._lu.lu is None:
                raise EstimationError(singular)
            self._check_globals(variable_name)
            return
        s = self.reduced()
        scaled = s.copy()
        scaled.data *= d[s.indices] * np.repeat(d, np.diff(s.indptr))  # D·S·D of the CSC S
        if self.size <= EIGEN_LIMIT:
            w, vec = np.linalg.eigh(scaled.toarray())
            if w[0] < RANK_TOLERANCE * w[-1]:
                null = vec[:, w < RANK_TOLERANCE * w[-1]]
                weight = np.linalg.norm(null, axis=1)
                big = np.flatnonzero(weight > 0.3 * weight.max())
                names = ", ".join(dict.fromkeys(variable_name(k) for k in big))
                raise EstimationError(
                    f"not determined by the observations: {names} ({null.shape[1]} direction(s); relative eigenvalue {w[0] / w[-1]:.1e} of the normal matrix)"
                )
            self._dense_scaled = (w, vec, d)
            # the LM's own symmetric-mode SuperLU (linsolve.factor_symmetric): 0.2 s on the 1 608-photo
            # block's S where scipy's default splu (COLAMD, partial pivoting) took ~7 s
            self._lu = factor_symmetric(scaled)
        else:
            self._selected = SelectedInverse(scaled, self.dc)
            self._lu = self._selected if self._selected.ok else None
        if self._lu is None:
            raise EstimationError(singular)

    def _check_globals(self, variable_name):
        """Big blocks: the globals are checked by their variance inflation Q_kk·(J_rᵀJ_r)_kk =
        (G⁻¹)_kk of the correlation form, which an undetermined one blows up to ~1/rounding
        (an eigenvalue of G at or below zero counts as 1e-20)."""
        w, vec = np.linalg.eigh(self._lu.schur)
        inflation = np.sum(vec * vec / np.maximum(w, 1e-20)[None, :], axis=1)
        bad = np.flatnonzero(~(inflation < 1.0 / RANK_TOLERANCE))
        if bad.size:
            g = self.size - self.dg + bad
            names = ", ".join(dict.fromkeys(variable_name(int(k)) for k in g))
            raise EstimationError(f"not determined by the observations: {names} (variance inflation {np.max(inflation[bad]):.1e})")

    # ---- covariances ----------------------------------------------------------------------
    def solve(self, rhs):
        """S⁻¹·rhs via the correlation-form factor."""
        d = self._d
        return d[:, None] * self._lu.solve(d[:, None] * rhs) if rhs.ndim == 2 else d * self._lu.solve(d * rhs)

    def global_covariance(self):
        """Q_gg (dg, dg) of the free globals."""
        if not self.dg:
            return np.zeros((0, 0))
        if isinstance(self._lu, BorderedFactor):  # Q_gg = D_g·G⁻¹·D_g
            d_g = self._d[self.size - self.dg :]
            q = np.linalg.inv(self._lu.schur) * d_g[:, None] * d_g[None, :]
            return 0.5 * (q + q.T)
        e = np.zeros((self.size, self.dg))
        e[self.dc * self.num_cameras + np.arange(self.dg), np.arange(self.dg)] = 1.0
        q = self.solve(e)[self.dc * self.num_cameras :]
        return 0.5 * (q + q.T)

    def q_rr(self):
        """Q_rr = S⁻¹ dense (unscaled; for the small systems of the eigen-decomposition's path)."""
        if self._dense_scaled is None:  # LAPACK potrf + potri of D·S·D (SuperLU's n solves were 8× slower)
            d = self._d
            scaled = (d[:, None] * self.s.toarray()) * d[None, :]
            chol, info = scipy.linalg.lapack.dpotrf(scaled, lower=1)
            inv, info2 = scipy.linalg.lapack.dpotri(chol, lower=1)
            if info or info2:
                raise EstimationError("the normal matrix is not positive definite at the solution")
            inv = np.tril(inv) + np.tril(inv, -1).T
            return d[:, None] * inv * d[None, :]
        w, vec, d = self._dense_scaled
        return (d[:, None] * vec) @ ((vec.T * d[None, :]) / w[:, None])

    def hat_blocks(self, obs_rows, prior_rows, group):
        """H_j (K, 2, 2) for model rows ``obs_rows`` (indices into the N observations) and for
        2-row prior entries starting at J_r rows ``prior_rows`` (no point part).

        Up to :data:`EIGEN_LIMIT` variables point by point from the dense Q_rr (``group`` (K,):
        a key per entry, the point, whose entries share the reduced columns their rows touch);
        above by :mod:`.redundancy` from the selected inverse."""
        if self._dense_scaled is not None:
            return self._hat_blocks_dense(obs_rows, prior_rows, group)
        blocks, h_rows, _ = self._block_statistics()
        h_model = np.empty_like(h_rows)
        h_model[self._order] = h_rows
        return np.concatenate([h_model[obs_rows], self._prior_hats(blocks, prior_rows)])

    def _inverse_blocks(self):
        """(:class:`~.redundancy.InverseBlocks` of Q_rr, w): Q_rr = diag(w)·Q·diag(w) for the
        blocks' Q (the dense unscaled Q_rr, or the selected inverse of the correlation form)."""
        c, dc, dg = self.num_cameras, self.dc, self.dg
        if self._dense_scaled is not None:
            return InverseBlocks.dense(self.q_rr(), c, dc, dg), np.ones(self.size)
        selected = self._selected
        if not dg:
            return InverseBlocks(selected.blocks, np.zeros((c, dc, 0)), np.zeros((0, 0))), self._d
        return InverseBlocks.bordered(selected, self._lu.x, np.linalg.inv(self._lu.schur), c, dc), self._d

    def _block_statistics(self):
        """(blocks, H (N, 2, 2) in the structure's order, M (P, 3, 3)) by :func:`~.redundancy.hat_and_point_blocks`, once."""
        if self._statistics is None:
            st, ee = self.structure, self._ee
            blocks, w = self._inverse_blocks()
            self._to_blocks = w / self._scale  # scaled columns -> the blocks' coordinates
            u = self._to_blocks
            nc = self.num_cameras * self.dc
            scale = u[:nc].reshape(-1, self.dc)[st.observed_cameras]  # the LM's camera columns -> the blocks'
            fg = None
            if self.dg and isinstance(self._fg, GlobalMap):  # Fg_j = Fc_j·M_c in the blocks' coordinates too
                fg = GlobalMap(self._fg.m * u[nc:] / scale[:, :, None])
            elif self.dg:
                fg = self._fg * u[nc:]
            v = Cholesky3(ee[0], ee[1], ee[2], ee[3], ee[4], ee[5])
            h, m = hat_and_point_blocks(st, blocks, self._fc, fg, self._e, v, camera_scale=scale)
            self._statistics = (blocks, h, m, v)
        return self._statistics[:3]

    def _prior_hats(self, blocks, prior_rows):
        """H (K, 2, 2) of the 2-row prior entries starting at J_r rows ``prior_rows``."""
        out = np.zeros((len(prior_rows), 2, 2))
        for (start, count, per), (_, jac, cols) in zip(self.prior_slices, self.prior_blocks):
            inside = np.flatnonzero((prior_rows >= start) & (prior_rows < start + count))
            if not inside.size:
                continue
            if per != 2:
                raise ValueError("hat blocks of prior entries of 2 rows only")
            entry = (prior_rows[inside] - start) // 2
            c = cols[entry]
            out[inside] = prior_hat_blocks(blocks, jac[entry] * self._to_blocks[c][:, None, :], c[:, 0] // self.dc, self.dc)
        return out

    def covariances(self):
        """(photos (C, dc, dc), photos × globals (C, dc, dg), points (P, 3, 3)): the a-priori
        covariances of the camera blocks, their cross terms with the free globals and the
        points at the solution, from the blocks of Q_rr (:mod:`.redundancy`); made once (the
        photos' and the points' precision both read them)."""
        if self._covariances is None:
            self._covariances = self._block_covariances()
        return self._covariances

    def _block_covariances(self):
        blocks, _, m = self._block_statistics()
        v, c, dc = self._statistics[3], self.num_cameras, self.dc
        w = self._to_blocks * self._scale  # the blocks' coordinates -> unscaled
        wc, wg = w[: c * dc].reshape(c, dc), w[c * dc :]
        cameras = np.arange(c)
        photos = blocks.pair(cameras, cameras) * wc[:, :, None] * wc[:, None, :]
        cross = blocks.cg * wc[:, :, None] * wg[None, None, :]
        linv = np.zeros((self.num_points, 3, 3))  # L_p⁻¹
        linv[:, 0, 0], linv[:, 1, 0], linv[:, 1, 1], linv[:, 2, 0], linv[:, 2, 1], linv[:, 2, 2] = v.i00, v.i10, v.i11, v.i20, v.i21, v.i22
        points = np.swapaxes(linv, 1, 2) @ (m + np.eye(3)) @ linv
        sp = self._point_scale.T
        return photos, cross, points * sp[:, :, None] * sp[:, None, :]

    def _hat_blocks_dense(self, obs_rows, prior_rows, group):
        """:meth:`hat_blocks` point by point from the dense Q_rr: a_j·Q·a_jᵀ costs (dc·k + dg)²
        per observation, not size²."""
        q = self.q_rr()
        n_obs = len(obs_rows)
        rows = np.concatenate([np.stack([2 * obs_rows, 2 * obs_rows + 1], 1).ravel(), np.stack([prior_rows, prior_rows + 1], 1).ravel()])
        j_r, j_p = self._sparse_jacobians()
        v_inv = self.v_inv
        p = self.num_points
        block_rows = np.repeat(np.arange(3 * p).reshape(p, 3), 3, axis=1).ravel()
        block_cols = np.tile(np.arange(3 * p).reshape(p, 3), (1, 3)).ravel()
        v_inv_sparse = scipy.sparse.csr_matrix((v_inv.ravel(), (block_rows, block_cols)), shape=(3 * p, 3 * p))
        g = (v_inv_sparse @ (j_p.T @ j_r)).tocsr()  # G = V⁻¹·B
        a = (j_r[rows] - j_p[rows] @ g).tocsr()
        a.eliminate_zeros()
        k = len(rows) // 2
        h = np.empty((k, 2, 2))
        order = np.argsort(group, kind="stable")
        bounds = np.flatnonzero(np.diff(np.asarray(group)[order])) + 1
        for members in np.split(order, bounds):
            sub = a[np.stack([2 * members, 2 * members + 1], 1).ravel()]
            cols = np.unique(sub.indices)
            dense = sub[:, cols].toarray().reshape(len(members), 2, len(cols))
            h[members] = np.einsum("kis,st,kjt->kij", dense, q[np.ix_(cols, cols)], dense)
        e = self._jacobians[1].transpose(2, 0, 1)[obs_rows]  # (K, 2, 3)
        h[:n_obs] += e @ v_inv[self.point_index[obs_rows]] @ np.swapaxes(e, 1, 2)
        return h


# ---- precision of the poses and points: diagonal blocks of the inverse ----------------------------
#: how the blocks of the inverse were had, by path (:class:`~.precision.Precision`'s ``method``)
#: points whose G_p·Q·G_pᵀ are formed at once on the dense path (memory: size × 3 × this)
POINT_BATCH = 384
SELECTED = "diagonal blocks of the inverse by selected inversion (Takahashi's recurrences on the sparse factor)"


def photo_covariances(normal) -> tuple:
    """(pose (C, dc, dc), pose × globals (C, dc, dg), globals (dg, dg), method): the blocks of
    Q_rr = S⁻¹ that the covariance of each pose block and of what it shares with the free
    globals needs. Up to :data:`EIGEN_LIMIT` reduced variables from the dense inverse; above,
    from the selected inverse (:meth:`NormalSystem.covariances`)."""
    c, dc, dg = normal.num_cameras, normal.dc, normal.dg
    nc = c * dc
    if normal._dense_scaled is None:
        pose, cross, _ = normal.covariances()
        return 0.5 * (pose + np.swapaxes(pose, 1, 2)), cross, normal.global_covariance(), SELECTED
    pose = np.empty((c, dc, dc))
    cross = np.empty((c, dc, dg))
    q = normal.q_rr()
    for b in range(c):
        x = q[:, b * dc : (b + 1) * dc]
        pose[b] = x[b * dc : (b + 1) * dc]
        cross[b] = x[nc:].T
    return 0.5 * (pose + np.swapaxes(pose, 1, 2)), cross, normal.global_covariance(), "dense inverse of the reduced normal matrix"


def point_covariances(normal, which=None) -> tuple:
    """(cov (K, 3, 3), method): the a-priori covariance V_p⁻¹ + G_p·Q_rr·G_pᵀ of the points
    ``which`` (indices of the normal system's points; None: all) with G = V⁻¹·J_pᵀ·J_r (the
    module docstring's Schur structure): with the dense Q_rr up to :data:`EIGEN_LIMIT`
    variables (:data:`POINT_BATCH` points at a time), else from the selected inverse
    (:meth:`NormalSystem.covariances`)."""
    which = np.arange(normal.num_points) if which is None else np.asarray(which, dtype=np.int64)
    if normal._dense_scaled is None:
        out = normal.covariances()[2][which]
        return 0.5 * (out + np.swapaxes(out, 1, 2)), SELECTED
    j_r, j_p = normal._sparse_jacobians()
    v_inv = normal.v_inv
    p = normal.num_points
    rows = np.repeat(np.arange(3 * p).reshape(p, 3), 3, axis=1).ravel()
    cols = np.tile(np.arange(3 * p).reshape(p, 3), (1, 3)).ravel()
    v_sparse = scipy.sparse.csr_matrix((v_inv.ravel(), (rows, cols)), shape=(3 * p, 3 * p))
    g = (v_sparse @ (j_p.T @ j_r)).tocsr()  # (3P, size)
    out = np.array(v_inv[which])
    q = normal.q_rr()
    step = max(1, POINT_BATCH // 3)
    for first in range(0, len(which), step):
        k = np.arange(first, min(len(which), first + step))
        sub = g[(which[k][:, None] * 3 + np.arange(3)).ravel()]  # (3k, size)
        m = (sub @ (sub @ q).T).reshape(len(k), 3, len(k), 3)  # G_k·Q·G_kᵀ
        out[k] += m[np.arange(len(k)), :, np.arange(len(k)), :]
    return 0.5 * (out + np.swapaxes(out, 1, 2)), "dense inverse of the reduced normal matrix"
