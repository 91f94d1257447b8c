"""The reduced camera system of a bundle: structure, Schur complement, solve, back-substitution.

Unknowns (in the solver's Jacobi-scaled coordinates): C camera blocks of ``dc`` parameters,
an optional global block of ``dg`` parameters shared by every observation, and P points of 3.
The reduced variables are ``[camera 0 … camera C−1, global]`` (size C·dc + dg); each
observation j touches the *extended* block ext(c_j) = camera c_j's columns plus the global
columns, of width w = dc + dg, through F_j = [J_camera | J_global] (2 × w).

Points are eliminated in closed form: V_p = Σ_j Jp_jᵀJp_j + D_p² = L_p·L_pᵀ (batched 3×3
Cholesky), Z_j = L_p⁻¹·(F_jᵀ Jp_j)ᵀ (3 × w), and

    S = Σ_j F_jᵀF_j + priors + D_c² − Σ_{j,k seen at the same point} Z_jᵀ Z_k.

Observations are sorted by camera so the per-camera sums are contiguous slices; the
cross terms are grouped by camera pair (one small GEMM per pair of cameras over all their
common points), so no Python runs per observation.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

__all__ = ["ReducedStructure", "Cholesky3", "point_sums", "factor_symmetric"]


def point_sums(point_index: np.ndarray, values: np.ndarray, num_points: int) -> np.ndarray:
    """Σ over observations of ``values`` (k, N) grouped by point -> (k, P), via bincount."""
    out = np.empty((values.shape[0], num_points))
    for row in range(values.shape[0]):
        out[row] = np.bincount(point_index, weights=values[row], minlength=num_points)
    return out


class Cholesky3:
    """Batched closed-form Cholesky of symmetric positive definite 3×3 blocks.

    Built from the 6 unique entries (a00, a01, a02, a11, a12, a22), each (P,). ``ok`` is
    False for a block that is not numerically positive definite. Keeps the entries of L⁻¹.
    """

    def __init__(self, a00, a01, a02, a11, a12, a22):
        with np.errstate(invalid="ignore", divide="ignore"):
            l00 = np.sqrt(a00)
            l10 = a01 / l00
            l20 = a02 / l00
            l11 = np.sqrt(a11 - l10 * l10)
            l21 = (a12 - l20 * l10) / l11
            l22 = np.sqrt(a22 - l20 * l20 - l21 * l21)
            self.i00, self.i11, self.i22 = 1.0 / l00, 1.0 / l11, 1.0 / l22
            self.i10 = -l10 * self.i00 * self.i11
            self.i21 = -l21 * self.i11 * self.i22
            self.i20 = -(l20 * self.i00 + l21 * self.i10) * self.i22
        self.ok = bool(np.all(np.isfinite(self.i22)) and np.all(np.isfinite(self.i20)))

    def solve_lower(self, b: np.ndarray, index=None) -> np.ndarray:
        """L⁻¹·b for b (3, ..., M) where column m uses block ``index[m]`` (block m if None)."""
        inv = (self.i00, self.i10, self.i11, self.i20, self.i21, self.i22)
        if index is not None:
            inv = np.take(np.stack(inv), index, axis=1)  # one C-ordered gather of 6 rows
        i00, i10, i11, i20, i21, i22 = inv
        out = np.empty_like(b)
        out[0] = i00 * b[0]
        out[1] = i10 * b[0] + i11 * b[1]
        out[2] = i20 * b[0] + i21 * b[1] + i22 * b[2]
        return out

    def solve_upper(self, b: np.ndarray) -> np.ndarray:
        """L⁻ᵀ·b for b (3, P)."""
        out = np.empty_like(b)
        out[2] = self.i22 * b[2]
        out[1] = self.i11 * b[1] + self.i21 * b[2]
        out[0] = self.i00 * b[0] + self.i10 * b[1] + self.i20 * b[2]
        return out


class ReducedStructure:
    """Index structure of the reduced camera system for fixed observations (built once).

    camera_index, point_index: (N,) observations, already sorted by camera (the solver sorts).
    Linear solver: ``dense`` (LAPACK Cholesky) or ``sparse`` (SuperLU on the CSR reduced
    matrix), see :meth:`solve`; ``auto`` takes dense when S is small (≤ 500 variables) or more
    than a fifth of its camera blocks are non-zero, else sparse. Measured (1 thread): Ladybug-49
    (441 variables, 83 % of blocks) dense 1.5 ms per solve; 150- and 500-camera strips
    (900 / 3 000 variables, ~6 % / 2 %) dense 10 / 270 ms, SuperLU 3 / 10 ms.
    """

    def __init__(self, camera_index, point_index, num_cameras, num_points, camera_dim, global_dim, linear_solver: str = "auto"):
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self.point_index = np.asarray(point_index, dtype=np.int64)
        if np.any(np.diff(self.camera_index) < 0):
            raise ValueError("observations must be sorted by camera")
        self.num_cameras, self.num_points = int(num_cameras), int(num_points)
        self.dc, self.dg = int(camera_dim), int(global_dim)
        self.width = self.dc + self.dg
        self.size = self.num_cameras * self.dc + self.dg
        if linear_solver not in ("auto", "dense", "sparse"):
            raise ValueError(f"linear_solver must be 'auto', 'dense' or 'sparse', got {linear_solver!r}")
        counts = np.bincount(self.camera_index, minlength=self.num_cameras)
        self.camera_starts = np.concatenate([[0], np.cumsum(counts)])
        self.observed_cameras = np.flatnonzero(counts > 0)
        self._build_pairs()
        if linear_solver == "auto":
            off_diagonal = np.count_nonzero(self.group_cameras[:, 0] != self.group_cameras[:, 1])
            density = (self.num_cameras + 2 * off_diagonal) / max(1, self.num_cameras) ** 2
            linear_solver = "dense" if self.size <= 500 or density > 0.2 else "sparse"
        self.linear_solver = linear_solver
        self._build_targets()

    def ext_columns(self, cameras: np.ndarray) -> np.ndarray:
        """(K,) cameras -> (K, w) reduced-variable indices of their extended blocks."""
        cols = cameras[:, None] * self.dc + np.arange(self.dc)[None, :]
        if self.dg:
            glob = np.broadcast_to(self.num_cameras * self.dc + np.arange(self.dg), (len(cameras), self.dg))
            cols = np.hstack([cols, glob])
        return cols

    def _build_pairs(self) -> None:
        """All pairs j < k of observations of one point, grouped by camera pair (c_j, c_k)."""
        by_point = np.argsort(self.point_index, kind="stable")  # within a point: by camera
        track = np.bincount(self.point_index, minlength=self.num_points)
        starts = np.concatenate([[0], np.cumsum(track)])[:-1]
        first, second = [], []
        for length in np.unique(track[track > 1]):
            rows = by_point[starts[track == length][:, None] + np.arange(length)[None, :]]
            a, b = np.triu_indices(int(length), k=1)
            first.append(rows[:, a].ravel())
            second.append(rows[:, b].ravel())
        first = np.concatenate(first) if first else np.zeros(0, np.int64)
        second = np.concatenate(second) if second else np.zeros(0, np.int64)
        key = self.camera_index[first] * self.num_cameras + self.camera_index[second]
        order = np.argsort(key, kind="stable")
        self.pair_first, self.pair_second, key = first[order], second[order], key[order]
        bounds = np.flatnonzero(np.diff(key)) + 1
        self.group_starts = np.concatenate([[0], bounds]).astype(np.int64) if key.size else np.zeros(0, np.int64)
        self.group_ends = np.concatenate([bounds, [key.size]]).astype(np.int64) if key.size else np.zeros(0, np.int64)
        first_key = key[self.group_starts]
        self.group_cameras = np.stack([first_key // self.num_cameras, first_key % self.num_cameras], 1)

    def _build_targets(self) -> None:
        """Row/column of every entry the diagonal blocks and the pair groups add to S."""
        w = self.width
        ext_diag = self.ext_columns(self.observed_cameras)
        ext_a = self.ext_columns(self.group_cameras[:, 0])
        ext_b = self.ext_columns(self.group_cameras[:, 1])
        rows = [np.repeat(ext_diag, w, axis=1), np.repeat(ext_a, w, axis=1), np.tile(ext_b, (1, w))]
        cols = [np.tile(ext_diag, (1, w)), np.tile(ext_b, (1, w)), np.repeat(ext_a, w, axis=1)]
        rows, cols = [r.ravel() for r in rows], [c.ravel() for c in cols]
        self.target_rows, self.target_cols = np.concatenate(rows), np.concatenate(cols)
        if self.linear_solver == "dense":
            self.target_flat = self.target_rows * self.size + self.target_cols

    def assemble(self, camera_blocks: np.ndarray, pair_blocks: np.ndarray, diagonal: np.ndarray):
        """S from per-camera extended blocks (K, w, w), pair-group blocks (G, w, w) (subtracted
        with their transposes) and the extra diagonal (size,). Dense ndarray or CSR matrix."""
        pairs = -pair_blocks.ravel()
        weights = np.concatenate([camera_blocks.ravel(), pairs, pairs])
        if self.linear_solver == "dense":
            s = np.bincount(self.target_flat, weights=weights, minlength=self.size * self.size)
            s = s.reshape(self.size, self.size)
            s[np.diag_indices(self.size)] += diagonal
            return s
        shape = (self.size, self.size)
        s = scipy.sparse.coo_matrix((weights, (self.target_rows, self.target_cols)), shape=shape).tocsr()
        return s + scipy.sparse.diags(diagonal, format="csr")

    def pair_products(self, z_rows: np.ndarray) -> np.ndarray:
        """Σ_{pairs in group} Z_jᵀ Z_k for every camera-pair group: (G, w, w).

        z_rows: (N, 3w), row j = Z_j (3 × w) row-major. Gathering whole rows of a 2-D array
        was 2.5× faster than gathering (N, 3, w) or the observation-last layout."""
        w = self.width
        if len(self.group_starts) == 0:
            return np.zeros((0, w, w))
        # One GEMM per camera pair. A single batched matmul over all pairs + reduceat was
        # slower even with 9 452 groups of ~17 pairs (165 ms vs 44 ms, 2 000-camera strip).
        x = np.take(z_rows, self.pair_first, axis=0)  # np.take: ~1.5× faster than z_rows[idx] here
        y = np.take(z_rows, self.pair_second, axis=0)
        x = x.reshape(-1, w)  # pair-major rows of 3: group g spans rows 3*start .. 3*end
        y = y.reshape(-1, w)
        out = np.empty((len(self.group_starts), w, w))
        for g, (s, e) in enumerate(zip((3 * self.group_starts).tolist(), (3 * self.group_ends).tolist())):
            np.dot(x[s:e].T, y[s:e], out=out[g])
        return out

    def camera_normal(self, rows: np.ndarray, rhs_rows: np.ndarray):
        """Per observed camera: Σ_j A_jᵀA_j (K, w, w) and Σ_j A_jᵀb_j (K, w).

        rows (N, m·w): A_j (m × w) row-major, observations by camera; rhs_rows (N, m): b_j."""
        w = self.width
        m = rows.shape[1] // w
        blocks = np.empty((len(self.observed_cameras), w, w))
        vectors = np.empty((len(self.observed_cameras), w))
        a2, b1 = rows.reshape(-1, w), rhs_rows.reshape(-1)
        for i, c in enumerate(self.observed_cameras.tolist()):
            s, e = m * int(self.camera_starts[c]), m * int(self.camera_starts[c + 1])
            np.dot(a2[s:e].T, a2[s:e], out=blocks[i])
            np.dot(a2[s:e].T, b1[s:e], out=vectors[i])
        return blocks, vectors

    def camera_apply(self, rows: np.ndarray, x: np.ndarray) -> np.ndarray:
        """A_j·x_ext(c_j) for every observation: rows (N, m·w) -> (N, m); x the reduced vector."""
        w = self.width
        m = rows.shape[1] // w
        out = np.zeros((rows.shape[0], m))
        a2, o1 = rows.reshape(-1, w), out.reshape(-1)
        glob = x[self.num_cameras * self.dc :]
        for c in self.observed_cameras.tolist():
            s, e = m * int(self.camera_starts[c]), m * int(self.camera_starts[c + 1])
            ext = x[c * self.dc : (c + 1) * self.dc]
            if self.dg:
                ext = np.concatenate([ext, glob])
            np.dot(a2[s:e], ext, out=o1[s:e])
        return out

    def reduced_vector(self, per_camera: np.ndarray) -> np.ndarray:
        """(K, w) sums over each observed camera's observations -> the reduced vector (size,)."""
        out = np.zeros(self.size)
        block = np.zeros((self.num_cameras, self.dc))
        block[self.observed_cameras] = per_camera[:, : self.dc]
        out[: self.num_cameras * self.dc] = block.ravel()
        if self.dg:
            out[self.num_cameras * self.dc :] = per_camera[:, self.dc :].sum(axis=0)
        return out

    def camera_sums(self, values: np.ndarray) -> np.ndarray:
        """Σ over observations of ``values`` (w, N) into the reduced vector (size,)."""
        if len(self.observed_cameras) == 0:
            return np.zeros(self.size)
        return self.reduced_vector(np.add.reduceat(values, self.camera_starts[self.observed_cameras], axis=1).T)

    def solve(self, s, rhs: np.ndarray):
        """Solve S·x = rhs; returns None when S is not numerically positive definite.

        Dense: LAPACK Cholesky (cho_factor). Sparse: :func:`factor_symmetric` (SuperLU)."""
        if self.linear_solver == "dense":
            return _dense_cholesky_solve(s, rhs)
        lu = factor_symmetric(s)
        if lu is None:
            return None
        x = lu.solve(rhs)
        if not np.all(np.isfinite(x)) or np.any(lu.U.diagonal() <= 0):
            return None
        return x


def factor_symmetric(s):
    """SuperLU factor of a symmetric positive definite sparse S, or None if exactly singular.

    scipy has no sparse Cholesky: SuperLU in its symmetric mode (the MMD ordering of S + Sᵀ,
    diagonal pivots), about half an LDLᵀ's speed. Measured (CPU seconds, one thread, a loaded
    machine) on the 1 608-photo aerial block's S (9 648 variables, 0.83 M non-zeros): this
    0.20–0.21 s per factorisation, 4.2 M non-zeros in L+U; COLAMD 7.4 M and 0.55 s; MMD_ATA
    5.6 M and 0.46 s; scipy's default (COLAMD, partial pivoting) 1 s and more; a camera-level
    ordering computed once (MMD, gtsam's COLAMD or METIS) 0.19–0.21 s, reverse Cuthill–McKee
    6.6 M; SuperLU's relax / panel_size 0.21–0.23 s; block-Jacobi preconditioned CG 0.27 s
    (322 iterations) at the first LM step and 1.8–2.6 s (2 200–3 600 iterations) at later ones
    for rtol 1e-6, symmetric Gauss–Seidel PCG 5.8 s. Earlier, on a 2 000-camera strip: splu
    0.05–0.07 s, spsolve 0.08 s, block-Jacobi CG 0.34 s (rtol 1e-6) — so splu.
    """
    try:
        return scipy.sparse.linalg.splu(scipy.sparse.csc_matrix(s), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    except RuntimeError:  # exactly singular
        return None


def _dense_cholesky_solve(s: np.ndarray, rhs: np.ndarray):
    """x = S⁻¹·rhs by LAPACK Cholesky (potrf/potrs), or None if S is not positive definite.

    Run it with the BLAS pools limited (see :mod:`._blas`): with numpy's and scipy's
    OpenBLAS threads both awake, a 441×441 factorisation took 100–170 ms instead of 1.5 ms."""
    try:
        factor = scipy.linalg.cho_factor(s, lower=True, overwrite_a=True, check_finite=True)
    except (np.linalg.LinAlgError, ValueError):
        return None
    return scipy.linalg.cho_solve(factor, rhs, check_finite=False)
