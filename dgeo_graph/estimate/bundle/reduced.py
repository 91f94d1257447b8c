"""The reduced camera system of a bundle: structure, Schur complement, solve, back-substitution.

Unknowns (in the solver's Jacobi-scaled coordinates): C camera blocks of ``dc`` parameters,
an optional global block of ``dg`` parameters shared by every observation, and P points of 3.
The reduced variables are ``[camera 0 … camera C−1, global]`` (size C·dc + dg). Observation
j (camera c_j, point p_j) has the Jacobian blocks Fc_j (2 × dc), Fg_j (2 × dg) and E_j (2 × 3).

Points are eliminated in closed form: V_p = Σ_j E_jᵀE_j + D_p² = L_p·L_pᵀ (batched 3×3
Cholesky). The global block is kept out of the per-observation products:
Zc_j = L_p⁻¹·E_jᵀ·Fc_j (3 × dc) per observation and Zg_p = L_p⁻¹·Σ_{j∈p} E_jᵀ·Fg_j (3 × dg)
per point, so that with A = Σ_j [Fc_j | Fg_j]ᵀ[Fc_j | Fg_j] + priors + D_c²

    S_cc' = A_cc' − Σ_{j∈c, k∈c', p_j = p_k} Zc_jᵀ·Zc_k   (camera pairs, dc × dc),
    S_cg  = A_cg − Σ_{j∈c} Zc_jᵀ·Zg_{p_j},                S_gg = A_gg − Σ_p Zg_pᵀ·Zg_p.

(The earlier form took each observation's camera and global columns together, w = dc + dg
wide, so every pair product was w × w: 12 × 12 instead of 6 × 6 for the rig.) When the
model's global Jacobian is a map of the camera Jacobian, Fg_j = Fc_j·M_{c_j} (the rig's
[b, l]: :class:`GlobalMap`), the observations' part of S is Tᵀ·S_cams·T with T = [I | M]:
S_cg = Σ_c' (S_cams)_cc'·M_c', S_gg = Σ_c M_cᵀ·S_cg, from the camera and pair blocks alone.

Observations are sorted by camera so the per-camera sums are contiguous slices; the cross
terms are grouped by camera pair (one small GEMM per pair of cameras over all their common
points), so no Python runs per observation. With a global block the sparse S is solved
bordered (:mod:`.linsolve`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ._kernels import Workers, camera_products, eliminate_points, pair_products
from ._observations import gathered_camera_products, observation_chunks
from .linsolve import Bordered, BorderedFactor, SparseCholesky, dense_cholesky_solve, factor_symmetric, sparse_method

__all__ = [
    "ReducedStructure",
    "CameraNormal",
    "GlobalMap",
    "Bordered",
    "BorderedFactor",
    "Cholesky3",
    "SparseCholesky",
    "point_sums",
    "factor_symmetric",
    "sparse_method",
]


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
        self._stacked = None  # the six rows as one (6, P) array, made by the first gather

    def solve_lower(self, b: np.ndarray, index=None) -> np.ndarray:
        """L⁻¹·b for b (3, ..., M) where column m uses block ``index[m]`` (block m if None)."""
        inv = (self.i00, self.i10, self.i11, self.i20, self.i21, self.i22)
        if index is not None:
            if self._stacked is None:
                self._stacked = np.stack(inv)  # (6, P), kept for the next chunk's gather
            inv = np.take(self._stacked, index, axis=1)  # one C-ordered gather of 6 rows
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


@dataclass(frozen=True)
class GlobalMap:
    """The global Jacobian as a map of the camera Jacobian: J_global_j = J_camera_j·M_{c_j}
    for every observation (the global block acts on the projection only through the
    camera's pose, as the rig's [b, l]); ``m`` (K, dc, dg) per observed camera. Passed
    instead of the per-observation Fg, it makes the global parts of S products of the
    camera blocks (no per-observation work for them)."""

    m: np.ndarray


@dataclass(frozen=True)
class CameraNormal:
    """A sum of per-observation products split like S: ``cc`` (K, dc, dc) and ``cg`` (K, dc,
    dg) per observed camera, ``gg`` (dg, dg) over all observations."""

    cc: np.ndarray
    cg: np.ndarray
    gg: np.ndarray

    def __sub__(self, other: CameraNormal) -> CameraNormal:
        return CameraNormal(self.cc - other.cc, self.cg - other.cg, self.gg - other.gg)


class ReducedStructure:
    """Index structure of the reduced camera system for fixed observations (built once).

    camera_index, point_index: (N,) observations, already sorted by camera (the solver sorts).
    Linear solver: ``dense`` (LAPACK Cholesky) or ``sparse`` (the CSC reduced matrix by
    :class:`~.linsolve.SparseCholesky`: CHOLMOD, or SuperLU by ``factorization`` or where
    scikit-sparse is missing), see :meth:`solve`; ``auto`` takes dense when S is small (≤ 500
    variables) or more than a fifth of its camera blocks are non-zero, else sparse.
    ``factorization`` tells the one used: ``dense``, ``cholmod`` or ``superlu``. Measured (1 thread): Ladybug-49
    (441 variables, 83 % of blocks) dense 1.5 ms per solve; 150- and 500-camera strips
    (900 / 3 000 variables, ~6 % / 2 %) dense 10 / 270 ms, SuperLU 3 / 10 ms.

    Per-observation Jacobian blocks are (N, m, d) arrays (observation-major, rows of m), e.g.
    Fc (N, 2, dc), Fg (N, 2, dg) or None when dg = 0. ``chunks``: the observation ranges
    (whole cameras, :func:`._observations.observation_chunks`) the elimination and the
    solver's per-observation work run on.
    """

    def __init__(self, camera_index, point_index, num_cameras, num_points, camera_dim, global_dim, linear_solver: str = "auto", factorization: str = "auto"):
        self.camera_index = np.asarray(camera_index, dtype=np.int64)
        self.point_index = np.asarray(point_index, dtype=np.int64)
        if np.any(np.diff(self.camera_index) < 0):
            raise ValueError("observations must be sorted by camera")
        self.num_cameras, self.num_points = int(num_cameras), int(num_points)
        self.dc, self.dg = int(camera_dim), int(global_dim)
        self.size = self.num_cameras * self.dc + self.dg
        if linear_solver not in ("auto", "dense", "sparse"):
            raise ValueError(f"linear_solver must be 'auto', 'dense' or 'sparse', got {linear_solver!r}")
        counts = np.bincount(self.camera_index, minlength=self.num_cameras)
        self.camera_starts = np.concatenate([[0], np.cumsum(counts)])
        self.observed_cameras = np.flatnonzero(counts > 0)
        self._slices = [(int(self.camera_starts[c]), int(self.camera_starts[c + 1])) for c in self.observed_cameras.tolist()]
        self._camera_slot = np.full(self.num_cameras, -1, dtype=np.int64)
        self._camera_slot[self.observed_cameras] = np.arange(len(self.observed_cameras))
        self.chunks = observation_chunks(self.camera_starts, len(self.point_index))
        self._build_pairs()
        if linear_solver == "auto":
            off_diagonal = np.count_nonzero(self.group_cameras[:, 0] != self.group_cameras[:, 1])
            density = (self.num_cameras + 2 * off_diagonal) / max(1, self.num_cameras) ** 2
            linear_solver = "dense" if self.size <= 500 or density > 0.2 else "sparse"
        self.linear_solver = linear_solver
        self.factorization = "dense" if linear_solver == "dense" else sparse_method(factorization)
        self._build_targets()
        self._extra = (np.zeros(0, np.int64), np.zeros(0, np.int64))
        self._pattern, self._cholesky, self._buffers = {}, {}, {}
        self.workers = Workers(1)  # the solver sets its threads (see _kernels)

    @functools.cached_property
    def point_incidence(self):
        """(P, N) CSR: row p has a one at each observation of point p (built on first use)."""
        n = len(self.point_index)
        return scipy.sparse.csr_matrix((np.ones(n), (self.point_index, np.arange(n))), shape=(self.num_points, n))

    @property
    def global_columns(self) -> np.ndarray:
        """(dg,) reduced-variable indices of the global block."""
        return self.num_cameras * self.dc + np.arange(self.dg)

    def pair_incidence(self, start: int, end: int):
        """(N, 2·(end − start)) CSR of pairs start..end: column k is the first observation of
        pair start + k, column end − start + k its second (built once per range)."""
        cache = self.__dict__.setdefault("_pair_incidence", {})
        if (start, end) not in cache:
            m = end - start
            rows = np.concatenate([self.pair_first[start:end], self.pair_second[start:end]])
            cache[(start, end)] = scipy.sparse.csr_matrix((np.ones(2 * m), (rows, np.arange(2 * m))), shape=(len(self.point_index), 2 * m))
        return cache[(start, end)]

    def camera_slot(self, cameras: np.ndarray) -> np.ndarray:
        """(K,) cameras -> their index among :attr:`observed_cameras` (−1 for one not observed)."""
        return self._camera_slot[np.asarray(cameras, dtype=np.int64)]

    def camera_columns(self, cameras: np.ndarray) -> np.ndarray:
        """(K,) cameras -> (K, dc) reduced-variable indices of their blocks."""
        return np.asarray(cameras)[:, None] * self.dc + np.arange(self.dc)[None, :]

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
        """Row and column in S of every value :meth:`assemble` adds, in its order: the
        camera blocks (K, dc, dc), the camera-global blocks (K, dc, dg) and their transposes,
        the global block (dg, dg), the pair blocks (G, dc, dc) and their transposes, the
        diagonal (size,)."""
        dc, dg = self.dc, self.dg
        cam = self.camera_columns(self.observed_cameras)  # (K, dc)
        glob = np.broadcast_to(self.global_columns, (len(cam), dg))
        a, b = self.camera_columns(self.group_cameras[:, 0]), self.camera_columns(self.group_cameras[:, 1])
        g = self.global_columns
        pieces = [
            (np.repeat(cam, dc, axis=1), np.tile(cam, (1, dc))),
            (np.repeat(cam, dg, axis=1), np.tile(glob, (1, dc))),
            (np.tile(glob, (1, dc)), np.repeat(cam, dg, axis=1)),
            (np.repeat(g, dg), np.tile(g, dg)),
            (np.repeat(a, dc, axis=1), np.tile(b, (1, dc))),
            (np.tile(b, (1, dc)), np.repeat(a, dc, axis=1)),
            (np.arange(self.size), np.arange(self.size)),
        ]
        self.target_rows = np.concatenate([r.ravel() for r, _ in pieces])
        self.target_cols = np.concatenate([c.ravel() for _, c in pieces])

    def set_extra(self, rows: np.ndarray, cols: np.ndarray) -> None:
        """Rows and columns of further values :meth:`assemble` receives (e.g. the priors'
        normal blocks); set before the first assembly."""
        rows, cols = np.asarray(rows, np.int64).ravel(), np.asarray(cols, np.int64).ravel()
        if not (np.array_equal(rows, self._extra[0]) and np.array_equal(cols, self._extra[1])):
            self._extra, self._pattern, self._cholesky = (rows, cols), {}, {}

    def _positions(self, bordered: bool):
        """Where each value of :meth:`assemble` goes, built once per layout: flat dense
        indices; or the CSC pattern (column-major unique entries) and each value's slot in
        it; or, ``bordered``, that of the camera block A and the flat index into the border
        [B; C] (size, dg) of the values in global columns (those in global rows of camera
        columns are the transposes and left out)."""
        key = "dense" if self.linear_solver == "dense" else ("bordered" if bordered and self.dg else "csc")
        if key not in self._pattern:
            rows = np.concatenate([self.target_rows, self._extra[0]])
            cols = np.concatenate([self.target_cols, self._extra[1]])
            if key == "dense":
                self._pattern[key] = rows * self.size + cols
            elif key == "csc":
                self._pattern[key] = _csc_pattern(rows, cols, self.size)
            else:
                nc = self.size - self.dg
                in_a, in_border = np.flatnonzero((rows < nc) & (cols < nc)), np.flatnonzero(cols >= nc)
                self._pattern[key] = (in_a, _csc_pattern(rows[in_a], cols[in_a], nc), in_border, rows[in_border] * self.dg + cols[in_border] - nc)
        return key, self._pattern[key]

    def prepare(self, bordered: bool = False) -> None:
        """Build the layout :meth:`assemble` will use now (after :meth:`set_extra`): the
        solver does so before the per-observation Jacobians exist, as the pattern's sort is
        the assembly's largest temporary (≈ 190 MB at 1.9 M observations)."""
        self._positions(bordered)

    def assemble(self, blocks: CameraNormal, pairs: np.ndarray, diagonal: np.ndarray, extra=None, bordered: bool = False):
        """S from the camera blocks, the pair-group blocks (G, dc, dc) (subtracted, with their
        transposes), the extra diagonal (size,) and the values of :meth:`set_extra`'s entries.
        Dense ndarray, CSC matrix, or with ``bordered`` (sparse, dg > 0) a :class:`Bordered`."""
        pieces = [blocks.cc.ravel(), blocks.cg.ravel(), blocks.cg.ravel(), blocks.gg.ravel(), -pairs.ravel(), -pairs.ravel(), diagonal]
        if extra is not None:
            pieces.append(np.asarray(extra).ravel())
        weights = np.concatenate(pieces)
        key, pattern = self._positions(bordered)
        if key == "dense":
            return np.bincount(pattern, weights=weights, minlength=self.size * self.size).reshape(self.size, self.size)
        if key == "csc":
            return _csc_matrix(pattern, weights, self.size)
        in_a, a_pattern, in_border, border_slot = pattern
        border = np.bincount(border_slot, weights=np.take(weights, in_border), minlength=self.size * self.dg).reshape(self.size, self.dg)
        return Bordered(_csc_matrix(a_pattern, np.take(weights, in_a), self.size - self.dg), border)

    def buffer(self, name: str, shape: tuple) -> np.ndarray:
        """A work array kept for the next call of the same name and shape (contents undefined)."""
        held = self._buffers.get(name)
        if held is None or held.shape != tuple(shape):
            held = self._buffers[name] = np.empty(shape)
        return held

    def release_buffers(self) -> None:
        """Drop the work arrays (a later call allocates them again)."""
        self._buffers = {}

    def pair_products(self, zc_rows: np.ndarray) -> np.ndarray:
        """Σ_{pairs in group} Zc_jᵀ Zc_k for every camera-pair group: (G, dc, dc), a work
        array overwritten by the next call (:func:`._kernels.pair_products`)."""
        return pair_products(self, zc_rows, self.workers, self.buffer)

    def camera_products(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Per observed camera Σ_{j∈c} A_jᵀB_j: a (N, m, p), b (N, m, q) -> (K, p, q); b (N, m)
        -> (K, p)."""
        return camera_products(self._slices, a, b, self.workers)

    def gathered_camera_products(self, a: np.ndarray, table: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Per observed camera Σ_{j∈c} A_jᵀ·table[index_j], gathered chunk by chunk: a (N, m, p),
        table (K, m) -> (K, p) or (K, m, q) -> (K, p, q)."""
        return gathered_camera_products(lambda sl, x, y: camera_products(sl, x, y, self.workers), self._slices, self.chunks, a, table, index)

    def normal(self, fc: np.ndarray, fg) -> CameraNormal:
        """Σ_j FᵀF of the observations' blocks Fc (N, m, dc), Fg (N, m, dg), a
        :class:`GlobalMap` or None."""
        cc = self.camera_products(fc, fc)
        if not self.dg:
            return CameraNormal(cc, np.zeros((len(cc), self.dc, 0)), np.zeros((0, 0)))
        if isinstance(fg, GlobalMap):
            cg = cc @ fg.m
            return CameraNormal(cc, cg, np.einsum("kia,kib->ab", fg.m, cg))
        fg2 = fg.reshape(-1, self.dg)
        return CameraNormal(cc, self.camera_products(fc, fg), fg2.T @ fg2)

    def gradient(self, fc: np.ndarray, fg, r: np.ndarray) -> np.ndarray:
        """Σ_j Fᵀr_j in the reduced variables (size,), r (N, m)."""
        per_camera = self.camera_products(fc, r)
        if isinstance(fg, GlobalMap):
            return self.reduced_vector(per_camera, np.einsum("kia,ki->a", fg.m, per_camera))
        glob = fg.reshape(-1, self.dg).T @ r.reshape(-1) if self.dg else np.zeros(0)
        return self.reduced_vector(per_camera, glob)

    def eliminate(self, v: Cholesky3, e: np.ndarray, fc: np.ndarray, fg, grad_p=None):
        """The points' part of S and of the right-hand side (see the module docstring).

        v: L_p of every point; e (2, 3, N) the point Jacobians; fc, fg the observations'
        blocks (N, 2, ·) (fg or a :class:`GlobalMap`); grad_p (3, P) the points' gradient or None. Returns (Σ Zᵀ Z as a
        :class:`CameraNormal`, the pair-group blocks (G, dc, dc), Σ_j Zᵀ·L⁻¹·g_p (size,) or None).
        Zc is made chunk by chunk of observations and held for a window of them
        (:func:`._kernels.eliminate_points`; all of them with per-observation global
        blocks); the pair blocks are a work array overwritten by the next call.
        """
        n, dg = len(self.point_index), self.dg
        mapped = isinstance(fg, GlobalMap)
        u_rows = None if grad_p is None else np.ascontiguousarray(v.solve_lower(grad_p).T)  # (P, 3) = (L⁻¹·g_p)ᵀ
        per_observation = fg if dg and not mapped else None
        cc, pairs, ztu, zc, zgo = eliminate_points(self, v, e, fc, per_observation, u_rows, self.workers, self.buffer)
        if mapped:
            return self._eliminate_mapped(cc, pairs, fg.m, ztu)
        if dg:
            zg = (self.point_incidence @ zgo.reshape(n, -1)).reshape(-1, 3, dg)  # (P, 3, dg)
            del zgo
            zg2 = zg.reshape(-1, dg)
            blocks = CameraNormal(cc, self.gathered_camera_products(zc, zg, self.point_index), zg2.T @ zg2)
        else:
            blocks = CameraNormal(cc, np.zeros((len(cc), self.dc, 0)), np.zeros((0, 0)))
        rhs = None
        if u_rows is not None:
            glob = zg2.T @ u_rows.reshape(-1) if dg else np.zeros(0)
            rhs = self.reduced_vector(ztu, glob)
        return blocks, pairs, rhs

    def _eliminate_mapped(self, cc, pairs, m, per_camera):
        """:meth:`eliminate` with a :class:`GlobalMap`: the camera rows of Σ ZᵀZ times M give
        its camera-global blocks, Mᵀ times those its global block (no per-observation work);
        ``per_camera`` Σ Zcᵀ·L⁻¹g_p (K, dc) or None."""
        slot = self._camera_slot
        a, b = slot[self.group_cameras[:, 0]], slot[self.group_cameras[:, 1]]
        cg = cc @ m  # Σ_c' (ZᵀZ)_cc'·M_c': the camera's own block, then its pair blocks
        np.add.at(cg, a, pairs @ m[b])
        np.add.at(cg, b, np.swapaxes(pairs, 1, 2) @ m[a])
        blocks = CameraNormal(cc, cg, np.einsum("kia,kib->ab", m, cg))
        rhs = None if per_camera is None else self.reduced_vector(per_camera, np.einsum("kia,ki->a", m, per_camera))
        return blocks, pairs, rhs

    def apply(self, fc: np.ndarray, fg, x: np.ndarray) -> np.ndarray:
        """F_j·x for every observation: (N, m); x the reduced vector; fg as in :meth:`normal`."""
        n, m = fc.shape[0], fc.shape[1]
        out = np.zeros((n, m))
        a2, o1 = fc.reshape(-1, self.dc), out.reshape(-1)
        x_c = x[: self.num_cameras * self.dc].reshape(self.num_cameras, self.dc)[self.observed_cameras]
        x_g = x[self.num_cameras * self.dc :]
        if isinstance(fg, GlobalMap):  # F_j·x = Fc_j·(x_c + M_c·x_g)
            x_c = x_c + fg.m @ x_g
        for k, (s, e) in enumerate(self._slices):
            np.dot(a2[m * s : m * e], x_c[k], out=o1[m * s : m * e])
        if self.dg and not isinstance(fg, GlobalMap):
            o1 += fg.reshape(-1, self.dg) @ x_g
        return out

    def reduced_vector(self, per_camera: np.ndarray, glob: np.ndarray) -> np.ndarray:
        """(K, dc) per observed camera and (dg,) -> the reduced vector (size,)."""
        out = np.zeros(self.size)
        block = out[: self.num_cameras * self.dc].reshape(self.num_cameras, self.dc)
        block[self.observed_cameras] = per_camera
        out[self.num_cameras * self.dc :] = glob
        return out

    def cholesky(self, bordered: bool) -> SparseCholesky:
        """The :class:`~.linsolve.SparseCholesky` of the layout's sparse matrix (S, or A when
        ``bordered``): its symbolic analysis is made once for the fixed pattern."""
        key = "bordered" if bordered and self.dg else "csc"
        if key not in self._cholesky:
            self._cholesky[key] = SparseCholesky(self.factorization)
        return self._cholesky[key]

    def solve(self, s, rhs: np.ndarray):
        """Solve S·x = rhs; returns None when S is not numerically positive definite.

        Dense: LAPACK Cholesky (cho_factor). Sparse: :meth:`cholesky`'s factor; a
        :class:`Bordered` S by the camera block's factor and the global block's Schur
        complement (the dense global rows made SuperLU ~40 % slower: 0.43 s against 0.29 s
        for the camera block of the 1 608-photo rig block)."""
        if self.linear_solver == "dense":
            return dense_cholesky_solve(s, rhs)
        if isinstance(s, Bordered):
            return s.solve(rhs, self.cholesky(True))
        factor = self.cholesky(False).factor(s)
        if factor is None:
            return None
        x = factor.solve(rhs)
        return x if np.all(np.isfinite(x)) else None


def _csc_pattern(rows, cols, size):
    """(slot of each entry, CSC indices, indptr) of the unique (row, col) entries."""
    unique, slot = np.unique(cols * size + rows, return_inverse=True)
    indptr = np.searchsorted(unique // size, np.arange(size + 1))
    return slot.ravel(), (unique % size).astype(np.int32), indptr.astype(np.int32)


def _csc_matrix(pattern, weights, size):
    """The CSC matrix of ``weights`` summed into ``pattern`` (from :func:`_csc_pattern`)."""
    slot, indices, indptr = pattern
    data = np.bincount(slot, weights=weights, minlength=len(indices))
    return scipy.sparse.csc_matrix((data, indices, indptr), shape=(size, size))
