"""Blocks of the inverse of a sparse symmetric positive definite matrix (selected inversion).

A (n × n, n = nb·b) is read in blocks of b variables (the cameras of a reduced system). The
blocks are ordered by a fill-reducing ordering of the block graph (METIS or AMD by CHOLMOD);
A = L·Lᵀ in that order, and Takahashi's recurrences give
Z = A⁻¹ on the block pattern of L, from the last block column to the first: with
L̃_RJ = L_RJ·L_JJ⁻¹ (R the block rows below J)

    Z_RJ = −Z_RR·L̃_RJ,        Z_JJ = (L_JJ·L_JJᵀ)⁻¹ − L̃_RJᵀ·Z_RJ,

where Z_RR is already known (the rows of a column of L are pairwise coupled in L). J runs
over the block supernodes (consecutive block columns sharing their rows below), one dense
step each (1 608-photo block: 453 steps for 1 608 cameras, 0.09 s against 0.29 s). That
pattern holds every pair of blocks A couples (the camera pairs that share a point), so the
blocks the statistics need cost one pass over L instead of n solves or a dense inverse.
Without scikit-sparse the inverse is dense (LAPACK) up to :data:`DENSE_FALLBACK_LIMIT`
variables, and above its columns are solved with SuperLU's factor, :data:`SOLVE_BATCH` at a
time (slow: one solve per variable).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse
import scipy.sparse.linalg

from .linsolve import SparseCholesky, cholmod, sparse_method

__all__ = ["SelectedInverse", "DENSE_FALLBACK_LIMIT"]

#: without CHOLMOD (the extra 'sparse') A⁻¹ is formed densely, up to this many variables (0.5 GB)
DENSE_FALLBACK_LIMIT = 8000
#: columns of A⁻¹ solved at once above it (memory: n × this)
SOLVE_BATCH = 384


def _block_ordering(a, b: int) -> np.ndarray:
    """A fill-reducing order (CHOLMOD's METIS, else AMD) of the nb blocks of A (from its block
    graph, read off the first scalar column of each block: A's blocks are dense; a block whose
    first column were empty would only cost fill)."""
    nb = a.shape[0] // b
    first = scipy.sparse.csc_matrix(a)[:, ::b]
    graph = scipy.sparse.csc_matrix((np.ones(first.nnz), first.indices // b, first.indptr), shape=(nb, nb))
    graph.sum_duplicates()
    graph.data[:] = 1.0
    graph = (graph + nb * scipy.sparse.identity(nb, format="csc")).tocsc()  # diagonally dominant: a factorisable stand-in
    chm = cholmod()
    try:
        return np.asarray(chm.analyze(graph, mode="simplicial", ordering_method="metis").P(), dtype=np.int64)
    except chm.CholmodError:
        return np.asarray(chm.analyze(graph, mode="simplicial", ordering_method="amd").P(), dtype=np.int64)


def _factor(a):
    """CHOLMOD's supernodal factor of A in its given order, or None if A is not positive definite."""
    chm = cholmod()
    factor = chm.analyze(a, mode="supernodal", ordering_method="natural")
    try:
        factor.cholesky_inplace(a)
    except chm.CholmodNotPositiveDefiniteError:
        return None
    if not np.array_equal(factor.P(), np.arange(a.shape[0])):
        raise RuntimeError("CHOLMOD permuted a matrix given in its natural order")
    return factor


def _dense_inverse(a):
    """A⁻¹ dense by LAPACK (potrf, potri), or None if A is not positive definite."""
    chol, info = scipy.linalg.lapack.dpotrf(a.toarray(), lower=1)
    if info:
        return None
    inv, info = scipy.linalg.lapack.dpotri(chol, lower=1)
    return None if info else np.tril(inv) + np.tril(inv, -1).T


class SelectedInverse:
    """The blocks of A⁻¹ (A: CSC, symmetric positive definite, ``block`` variables per block)
    on the block pattern of its Cholesky factor (module docstring). ``ok`` is False when A is
    not numerically positive definite. :meth:`blocks` reads them by the original block indices
    (the recurrences run on the first call); :meth:`solve` solves with the factor.
    """

    def __init__(self, a, block: int, method: str = "auto"):
        a = scipy.sparse.csc_matrix(a)
        self.b, self.nb = int(block), a.shape[0] // int(block)
        if self.nb * self.b != a.shape[0]:
            raise ValueError(f"a {a.shape[0]}-variable matrix is not made of blocks of {block}")
        self._dense, self._z, self._lu = None, None, None
        if sparse_method(method) == "superlu":
            if a.shape[0] > DENSE_FALLBACK_LIMIT:
                self._lu = SparseCholesky("superlu").factor(a)
                self.ok = self._lu is not None
            else:
                self._dense = _dense_inverse(a)
                self.ok = self._dense is not None
            return
        order = _block_ordering(a, self.b) if self.nb > 1 else np.zeros(self.nb, np.int64)
        self._where = np.empty(self.nb, np.int64)
        self._where[order] = np.arange(self.nb)
        self._scalar = (order[:, None] * self.b + np.arange(self.b)).ravel()
        self._factor = _factor(a[self._scalar][:, self._scalar].tocsc())
        self.ok = self._factor is not None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """A⁻¹·rhs (rhs (n,) or (n, k)) by the factor."""
        if self._dense is not None:
            return self._dense @ rhs
        if self._lu is not None:
            return self._lu.solve(rhs)
        out = np.empty_like(rhs, dtype=np.float64)
        out[self._scalar] = self._factor.solve_A(rhs[self._scalar])
        return out

    def _inverse(self) -> np.ndarray:
        """The Z blocks, made on first use (the factor becomes CHOLMOD's simplicial LLᵀ then)."""
        if self._z is None:
            self._blocks_of(scipy.sparse.csc_matrix(self._factor.L()))
            self._z = self._takahashi()
        return self._z

    def _blocks_of(self, lower) -> None:
        """L as block columns: pointers, sorted block rows (the diagonal first), keys, (nnzb, b, b) blocks.

        The block rows of block column J are those of its last scalar column: a column's rows
        below its parent are in the parent's (elimination tree), and within the dense diagonal
        block the parent of a column is the next one. The arrays as long as L's entries are
        int32 (a row, a column, a slot: fewer than 2**31 entries of a factor that fits in
        memory); only the keys (J·nb + block row) are int64. At 12 797 photos (L 25 M
        entries) int64 throughout touched 1.2 GB of fresh memory and took 1.36 s."""
        b, nb = self.b, self.nb
        indptr, indices = lower.indptr.astype(np.int64), lower.indices.astype(np.int32, copy=False)
        last = np.arange(nb) * b + b - 1
        counts = indptr[last + 1] - indptr[last]
        at = np.repeat(indptr[last] - np.cumsum(np.r_[0, counts[:-1]]), counts) + np.arange(counts.sum())
        column = np.repeat(np.arange(nb), counts)
        block_row = indices[at].astype(np.int64) // b
        new = np.r_[True, (np.diff(block_row) != 0) | (np.diff(column) != 0)]
        keys = column[new] * nb + block_row[new]
        key_column, key_row = column[new], block_row[new]  # each key's block column and row
        per_column = np.diff(indptr)
        cols = np.repeat(np.arange(lower.shape[1], dtype=np.int32), per_column)
        block_row = indices // np.int32(b)
        self._ptr = np.searchsorted(key_column, np.arange(nb + 1))
        # a scalar column of block J holds J's block rows from J on, as a rule all of them: its
        # entry's slot is then J's first one plus the block rows before it in the column (checked;
        # else searched: 3× the time)
        change = np.ones(len(indices), bool)
        np.not_equal(block_row[1:], block_row[:-1], out=change[1:])
        change[indptr[:-1][per_column > 0]] = True
        slot = np.cumsum(change, dtype=np.int32)
        slot -= np.repeat(slot[np.minimum(indptr[:-1], max(len(slot) - 1, 0))], per_column)
        block_col = cols // np.int32(b)
        slot += self._ptr.astype(np.int32)[block_col]
        if slot.size and (
            slot.max() >= len(keys)
            or not (np.array_equal(key_column.astype(np.int32)[slot], block_col) and np.array_equal(key_row.astype(np.int32)[slot], block_row))
        ):
            slot = np.searchsorted(keys, block_col.astype(np.int64) * nb + block_row).astype(np.int32)
        del block_col, block_row, change
        self._keys = keys
        self._lb = np.zeros((len(keys), b, b))
        if len(keys) * b * b >= 2**31:  # the flat index of a block entry needs int64 (a 17 GB factor)
            slot = slot.astype(np.int64)
        slot *= np.int32(b)
        slot += indices % np.int32(b)
        slot *= np.int32(b)
        slot += cols % np.int32(b)
        self._lb.reshape(-1)[slot] = lower.data  # (slot, row in block, column in block), flat: 6× faster than three index arrays
        self._rows = key_row

    def _supernodes(self) -> np.ndarray:
        """Starts (S + 1,) of the block supernodes: runs of block columns J, J + 1, … where each
        one's rows below its diagonal are the next column followed by that column's rows below
        its diagonal (the rows are then shared: one dense step takes the run)."""
        ptr, rows, nb = self._ptr, self._rows, self.nb
        counts = np.diff(ptr)
        j = np.flatnonzero((counts[:-1] == counts[1:] + 1) & (counts[:-1] > 1))
        j = j[rows[ptr[j] + 1] == j + 1]
        length = counts[j] - 2  # rows below J + 1 to compare
        offset = np.repeat(np.cumsum(length) - length, length)
        at = np.arange(int(length.sum())) - offset
        same = np.ones(len(j), bool)
        if at.size:
            owner = np.repeat(np.arange(len(j)), length)
            differ = rows[np.repeat(ptr[j] + 2, length) + at] != rows[np.repeat(ptr[j + 1] + 1, length) + at]
            same = np.bincount(owner, weights=differ, minlength=len(j)) == 0
        merged = np.zeros(nb, bool)
        merged[j[same] + 1] = True  # column J + 1 continues J's supernode
        return np.r_[np.flatnonzero(~merged), nb]

    def _takahashi(self) -> np.ndarray:
        """Z blocks on L's block pattern (the recurrences of the module docstring), one dense
        step per supernode S (:meth:`_supernodes`): with L_SS its k·b × k·b diagonal part and R
        the blocks below, Z_RS = −Z_RR·L̃_RS and Z_SS = (L_SS·L_SSᵀ)⁻¹ − L̃_RSᵀ·Z_RS."""
        b, nb, keys, lb, ptr, rows = self.b, self.nb, self._keys, self._lb, self._ptr, self._rows
        z = np.empty_like(lb)
        starts = self._supernodes()
        pairs = {}
        for j0, j1 in zip(starts[-2::-1].tolist(), (starts[:0:-1] - 1).tolist()):
            k = j1 - j0 + 1
            kb = k * b
            r = int(ptr[j1 + 1] - ptr[j1]) - 1
            inside = [int(ptr[i]) + np.arange(j1 - i + 1) for i in range(j0, j1 + 1)]  # rows i..j1 of column i
            col = np.repeat(np.arange(k), np.arange(k, 0, -1))
            row = np.concatenate([np.arange(i, k) for i in range(k)])
            at = np.concatenate(inside)
            lss = np.zeros((k, k, b, b))
            lss[row, col] = lb[at]
            lss = lss.transpose(0, 2, 1, 3).reshape(kb, kb)
            dinv, info = scipy.linalg.lapack.dpotri(lss, lower=1)  # (L_SS·L_SSᵀ)⁻¹, its lower triangle
            if info:
                raise np.linalg.LinAlgError("a singular diagonal block in the factor")
            dinv = np.tril(dinv) + np.tril(dinv, -1).T
            if r == 0:
                zss = dinv
            else:
                below = rows[int(ptr[j1]) + 1 : int(ptr[j1 + 1])]
                under = (ptr[j0 : j1 + 1, None] + (j1 - np.arange(j0, j1 + 1) + 1)[:, None] + np.arange(r)[None, :]).T  # (r, k)
                lrs = lb[under].transpose(0, 2, 1, 3).reshape(r * b, kb)
                lt = scipy.linalg.solve_triangular(lss, lrs.T, lower=True, trans="T").T  # L̃_RS = L_RS·L_SS⁻¹
                if r not in pairs:
                    pairs[r] = np.tril_indices(r)
                ii, kk = pairs[r]
                known = z[np.searchsorted(keys, below[kk] * nb + below[ii])]  # Z[R_i, R_k], i ≥ k
                zrr = np.empty((r, b, r, b))  # Z_RR laid out as its (r·b × r·b) matrix
                zrr[kk, :, ii, :] = np.swapaxes(known, 1, 2)
                zrr[ii, :, kk, :] = known
                zrs = -(zrr.reshape(r * b, r * b) @ lt)
                z[under] = zrs.reshape(r, b, k, b).transpose(0, 2, 1, 3)
                zss = dinv - lt.T @ zrs
                zss = 0.5 * (zss + zss.T)
            z[at] = zss.reshape(k, b, k, b).transpose(0, 2, 1, 3)[row, col]
        return z

    def _solved_blocks(self, i, j) -> np.ndarray:
        """(A⁻¹)_ij from the columns of block j solved with SuperLU's factor."""
        b, n = self.b, self.nb * self.b
        out = np.empty((len(i), b, b))
        columns = np.unique(j)
        step = max(1, SOLVE_BATCH // b)
        for first in range(0, len(columns), step):
            batch = columns[first : first + step]
            rhs = np.zeros((n, len(batch) * b))
            rhs[(batch[:, None] * b + np.arange(b)).ravel(), np.arange(len(batch) * b)] = 1.0
            x = self._lu.solve(rhs).reshape(self.nb, b, len(batch), b)
            take = np.flatnonzero(np.isin(j, batch))
            out[take] = x[i[take], :, np.searchsorted(batch, j[take]), :]
        return out

    def blocks(self, i, j) -> np.ndarray:
        """(K, b, b) blocks (A⁻¹)_ij for block indices i, j (K,); each pair must be coupled in L
        (any pair A couples is). KeyError for one that is not."""
        i, j = np.asarray(i, np.int64), np.asarray(j, np.int64)
        if self._dense is not None:
            b = self.b
            return self._dense.reshape(self.nb, b, self.nb, b)[i, :, j, :]
        if self._lu is not None:
            return self._solved_blocks(i, j)
        pi, pj = self._where[i], self._where[j]
        lo, hi = np.minimum(pi, pj), np.maximum(pi, pj)
        want = lo * self.nb + hi
        self._inverse()
        pos = np.minimum(np.searchsorted(self._keys, want), len(self._keys) - 1)
        if not np.array_equal(self._keys[pos], want):
            raise KeyError("a block of the inverse outside the factor's pattern")
        out = self._inverse()[pos]
        swap = pi < pj  # stored is Z[hi, lo]; Z[i, j] = Z[j, i]ᵀ when i comes first
        out[swap] = np.swapaxes(out[swap], 1, 2)
        return out
