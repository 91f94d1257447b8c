"""Hat blocks (redundancy numbers) and point / photo covariances of a bundle from blocks of
Q = S⁻¹, the inverse reduced normal matrix (:mod:`.covariance`), with no loop over points.

Notation of :mod:`.reduced`: observation j of point p, camera c_j, whitened blocks Fc_j, Fg_j,
E_j; V_p = L_p·L_pᵀ; Y_j = L_p⁻¹·E_jᵀ (3 × 2), Zc_j = Y_j·Fc_j, Zg_p = Σ_{j∈p} Y_j·Fg_j and
W_p = [Zc_j … | Zg_p] over the point's observations and the globals. The reduced row of j
after the points' elimination is a_j = f_j − Y_jᵀ·W_p (f_j = [Fc_j at c_j | Fg_j]), and

    H_j = a_j·Q·a_jᵀ + Y_jᵀY_j = f_j·Q·f_jᵀ − C_j − C_jᵀ + Y_jᵀ·(I + M_p)·Y_j,
    C_j = (Fc_j·U_jᵀ + Fg_j·T_pᵀ)·Y_j,    M_p = W_p·Q·W_pᵀ = Σ_{k∈p} U_k·Zc_kᵀ + T_p·Zg_pᵀ,

with U_j = Σ_{k∈p} Zc_k·Q_{c_k c_j} + Zg_p·Q_{g c_j} (3 × dc) and T_p = Σ_{k∈p} Zc_k·Q_{c_k g}
+ Zg_p·Q_gg (3 × dg). U needs Q's block of every camera pair sharing a point: the pair groups
of :class:`~.reduced.ReducedStructure`, one GEMM per camera pair. The point's covariance is
V_p⁻¹ + G_p·Q·G_pᵀ = L_p⁻ᵀ·(I + M_p)·L_p⁻¹.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from .reduced import GlobalMap

__all__ = ["InverseBlocks", "folded_blocks", "hat_and_point_blocks", "per_camera", "prior_hat_blocks"]

#: camera pairs (observation pairs of one point) per chunk of :func:`_pair_terms` (memory: ~600 B each)
PAIR_CHUNK = 65536


class InverseBlocks:
    """Blocks of Q over [C cameras of ``dc`` | ``dg`` globals]: ``pair(a, b)`` (K, dc, dc),
    ``cg`` (C, dc, dg), ``gg`` (dg, dg). From a dense Q (:meth:`dense`) or from a
    :class:`~.selinv.SelectedInverse` of the camera block A of a bordered S with X = A⁻¹B and
    G = C − BᵀX (:meth:`bordered`: Q_AA = A⁻¹ + X·G⁻¹·Xᵀ, Q_Ag = −X·G⁻¹, Q_gg = G⁻¹)."""

    def __init__(self, pair, cg, gg):
        self.pair, self.cg, self.gg = pair, cg, gg

    @classmethod
    def dense(cls, q, num_cameras, dc, dg):
        nc = num_cameras * dc
        q4 = q[:nc, :nc].reshape(num_cameras, dc, num_cameras, dc).transpose(0, 2, 1, 3)
        return cls(lambda a, b: q4[a, b], q[:nc, nc:].reshape(num_cameras, dc, dg), q[nc:, nc:])

    @classmethod
    def bordered(cls, selected, x, ginv, num_cameras, dc):
        dg = ginv.shape[0]
        xc = x.reshape(num_cameras, dc, dg)
        xg = xc @ ginv

        def pair(a, b):
            return selected.blocks(a, b) + xg[a] @ np.swapaxes(xc[b], 1, 2)

        return cls(pair, -xg, ginv)


def per_camera(st, rows, blocks, first: int = 0):
    """rows (n, m, k) by each observation's camera block: (n, m, q) with blocks (K, k, q) per
    observed camera; ``rows`` are observations ``first`` .. ``first`` + n (whole cameras: a
    chunk of :attr:`~.reduced.ReducedStructure.chunks`, or all of them)."""
    n, m = rows.shape[0], rows.shape[1]
    out = np.empty((n, m, blocks.shape[2]))
    flat, o = rows.reshape(n * m, -1), out.reshape(n * m, -1)
    starts = st.camera_starts[st.observed_cameras]
    k0, k1 = int(np.searchsorted(starts, first)), int(np.searchsorted(starts, first + n))
    ends = st.camera_starts[st.observed_cameras + 1]
    for k, c, e in zip(range(k0, k1), (starts[k0:k1] - first).tolist(), (ends[k0:k1] - first).tolist()):
        np.dot(flat[m * c : m * e], blocks[k], out=o[m * c : m * e])
    return out


def _pair_terms(st, zc, q_pairs, out):
    """Σ_{k∈p, k≠j} Zc_k·Q_{c_k c_j} for every observation j, added to ``out`` (N, 3, dc) and
    returned: one GEMM per camera pair, each chunk's two products summed into the chunk's
    observations by a CSC incidence (one entry per column, no sort of its entries; the CSR of
    :meth:`~.reduced.ReducedStructure.pair_incidence` cost 0.07 s to build at 396 photos).
    Chunks of :data:`PAIR_CHUNK` pairs keep the work arrays small: fresh pages cost more than
    the products (396 photos: 0.08 s against 0.12 s with 262 144 pairs a chunk)."""
    n, dc = zc.shape[0], zc.shape[2]
    total = len(st.pair_first)
    if not total:
        return out
    rows, acc = zc.reshape(n, 3 * dc), out.reshape(n, 3 * dc)
    starts, ends = st.group_starts.tolist(), st.group_ends.tolist()
    bounds = np.searchsorted(st.group_starts, np.arange(0, total + PAIR_CHUNK, PAIR_CHUNK)).tolist()
    size = min(total, max([ends[g1 - 1] - starts[g0] for g0, g1 in zip(bounds[:-1], bounds[1:]) if g1 > g0], default=0))
    x, y, to = np.empty((size, 3 * dc)), np.empty((size, 3 * dc)), np.empty((2 * size, 3 * dc))  # reused by every chunk
    where = np.full(n, -1, dtype=np.int64)
    for g0, g1 in zip(bounds[:-1], bounds[1:]):
        if g0 == g1:
            continue
        p0, p1 = starts[g0], ends[g1 - 1]
        m = p1 - p0
        first, second = st.pair_first[p0:p1], st.pair_second[p0:p1]
        np.take(rows, first, axis=0, out=x[:m])  # Zc_j of the pair's first observation
        np.take(rows, second, axis=0, out=y[:m])
        x2, y2, t0, t1 = x[:m].reshape(-1, dc), y[:m].reshape(-1, dc), to[:m].reshape(-1, dc), to[m : 2 * m].reshape(-1, dc)
        for g in range(g0, g1):
            s, e = 3 * (starts[g] - p0), 3 * (ends[g] - p0)
            np.dot(y2[s:e], q_pairs[g].T, out=t0[s:e])  # to the first: Zc_k·Q_{c_k c_j}, Q_{c_k c_j} = Q_{c_j c_k}ᵀ
            np.dot(x2[s:e], q_pairs[g], out=t1[s:e])  # to the second
        where[first] = 0  # the chunk's observations, ascending, and each pair end's place among them
        where[second] = 0
        touched = np.flatnonzero(where == 0)
        where[touched] = np.arange(len(touched))
        incidence = scipy.sparse.csc_matrix((np.ones(2 * m), np.concatenate([where[first], where[second]]), np.arange(2 * m + 1)), shape=(len(touched), 2 * m))
        acc[touched] += incidence @ to[: 2 * m]
        where[touched] = -1
    return out


def folded_blocks(st, blocks, m):
    """(Q̂ of the observed cameras (K, dc, dc), Q̂ of the pair groups (G, dc, dc)) for a global
    block that acts through the cameras (Fg_j = Fc_j·M_{c_j}, ``m`` (K, dc, dg) per observed
    camera): Q̂_ab = P_a·Q_[a g][b g]·P_bᵀ with P_a = [I | M_a], so that f_j·Q·f_kᵀ =
    Fc_j·Q̂_{c_j c_k}·Fc_kᵀ and the hat blocks need the camera terms only."""
    oc = st.observed_cameras
    cg = blocks.cg[oc]  # (K, dc, dg)
    x = cg + m @ blocks.gg  # Q_ag + M_a·Q_gg

    def fold(a, b, q_ab):
        return q_ab + m[a] @ np.swapaxes(cg[b], 1, 2) + x[a] @ np.swapaxes(m[b], 1, 2)

    k = np.arange(len(oc))
    ga, gb = st.camera_slot(st.group_cameras[:, 0]), st.camera_slot(st.group_cameras[:, 1])
    return fold(k, k, blocks.pair(oc, oc)), fold(ga, gb, blocks.pair(st.group_cameras[:, 0], st.group_cameras[:, 1]))


def _mapped_hat_blocks(st, blocks, fc, m, yt, zc, camera_scale=None):
    """:func:`hat_and_point_blocks` for Fg_j = Fc_j·M_{c_j}: the camera-only formulas with Q̂
    (:func:`folded_blocks`) in place of Q's camera blocks (U_j = Σ_k Zc_k·Q̂_{c_k c_j}, M_p =
    Σ_k U_k·Zc_kᵀ, C_j = Fc_j·U_jᵀ·Y_j): no per-observation pass for the globals. With
    ``camera_scale`` (K, dc) fc and zc are in coordinates s times the blocks' (Fc·diag(s) in
    theirs): Q̂_ab becomes diag(s_a)·Q̂_ab·diag(s_b) instead of every row of Fc being scaled."""
    n, pt = fc.shape[0], st.point_index
    q_cc, q_pairs = folded_blocks(st, blocks, m)
    if camera_scale is not None:
        ga, gb = st.camera_slot(st.group_cameras[:, 0]), st.camera_slot(st.group_cameras[:, 1])
        q_cc = camera_scale[:, :, None] * q_cc * camera_scale[:, None, :]
        q_pairs = camera_scale[ga][:, :, None] * q_pairs * camera_scale[gb][:, None, :]
    u = _pair_terms(st, zc, q_pairs, per_camera(st, zc, q_cc))  # U_j
    mp = (st.point_incidence @ np.matmul(u, np.swapaxes(zc, 1, 2)).reshape(n, 9)).reshape(-1, 3, 3)  # M_p
    # Fc·Q̂_cc·Fcᵀ − C_j − C_jᵀ with C_jᵀ = Y_jᵀ·U_j·Fc_jᵀ: the symmetric part of (Fc·Q̂_cc − 2·Y_jᵀ·U_j)·Fc_jᵀ,
    # chunk by chunk of observations (the same values: each observation's products are its own;
    # the temporaries a chunk's, not (N, 2, 6) and (N, 3, 3) of the whole block)
    h = np.empty((n, 2, 2))
    for s, e in st.chunks:
        y_s = yt[s:e]
        a = per_camera(st, fc[s:e], q_cc, s)
        a -= 2.0 * np.matmul(np.swapaxes(y_s, 1, 2), u[s:e])
        x = np.matmul(a, np.swapaxes(fc[s:e], 1, 2))
        inner = np.take(mp, pt[s:e], axis=0)
        inner += np.eye(3)
        h_s = np.matmul(np.swapaxes(y_s, 1, 2), np.matmul(inner, y_s))
        h_s += 0.5 * (x + np.swapaxes(x, 1, 2))
        h[s:e] = h_s
    return h, mp


def hat_and_point_blocks(st, blocks, fc, fg, e, v, camera_scale=None):
    """(H (N, 2, 2), M (P, 3, 3)) of the observations of ``st`` in its order (module docstring).

    blocks: :class:`InverseBlocks` of Q in the coordinates of fc (N, 2, dc), fg (N, 2, dg), a
    :class:`~.reduced.GlobalMap` (Fg_j = Fc_j·M_{c_j} in these coordinates: :func:`_mapped_hat_blocks`)
    or None, and e (2, 3, N); v the points' :class:`~.reduced.Cholesky3`. ``camera_scale``
    (K, dc) per observed camera: fc is given in coordinates s times the blocks' (theirs is
    Fc·diag(s); fg and the globals' blocks are in the blocks' coordinates)."""
    n, dg = fc.shape[0], st.dg
    pt = st.point_index
    yt = np.ascontiguousarray(v.solve_lower(e.transpose(1, 0, 2), pt).transpose(2, 0, 1))  # Y_j (N, 3, 2)
    if dg and isinstance(fg, GlobalMap):
        return _mapped_hat_blocks(st, blocks, fc, fg.m, yt, np.matmul(yt, fc), camera_scale)
    if camera_scale is not None:
        fc = fc * camera_scale[st.camera_slot(st.camera_index)][:, None, :]
    zc = np.matmul(yt, fc)  # (N, 3, dc)
    oc = st.observed_cameras
    q_cc = blocks.pair(oc, oc)  # (K, dc, dc)
    u = _pair_terms(st, zc, blocks.pair(st.group_cameras[:, 0], st.group_cameras[:, 1]), per_camera(st, zc, q_cc))  # U_j
    if dg:
        q_cg = blocks.cg[oc]  # (K, dc, dg)
        zg = (st.point_incidence @ np.matmul(yt, fg).reshape(n, 3 * dg)).reshape(-1, 3, dg)  # Zg_p
        u += per_camera(st, np.take(zg, pt, axis=0), np.ascontiguousarray(np.swapaxes(q_cg, 1, 2)))
    f_u = np.matmul(fc, np.swapaxes(u, 1, 2))  # Fc_j·U_jᵀ (N, 2, 3)
    fqf = np.matmul(per_camera(st, fc, q_cc), np.swapaxes(fc, 1, 2))  # Fc·Q_cc·Fcᵀ
    m = st.point_incidence @ np.matmul(u, np.swapaxes(zc, 1, 2)).reshape(n, 9)  # Σ U_k·Zc_kᵀ
    if dg:
        t = (st.point_incidence @ per_camera(st, zc, q_cg).reshape(n, 3 * dg)).reshape(-1, 3, dg) + zg @ blocks.gg  # T_p
        m += np.matmul(t, np.swapaxes(zg, 1, 2)).reshape(-1, 9)
        f_u += np.matmul(fg, np.swapaxes(np.take(t, pt, axis=0), 1, 2))
        cross = np.matmul(per_camera(st, fc, q_cg), np.swapaxes(fg, 1, 2))  # Fc·Q_cg·Fgᵀ
        fqf += cross + np.swapaxes(cross, 1, 2) + np.matmul(fg @ blocks.gg, np.swapaxes(fg, 1, 2))
    m = m.reshape(-1, 3, 3)
    c = np.matmul(f_u, yt)  # C_j (N, 2, 2)
    inner = np.take(m, pt, axis=0) + np.eye(3)
    h = fqf - c - np.swapaxes(c, 1, 2) + np.matmul(np.swapaxes(yt, 1, 2), np.matmul(inner, yt))
    return h, m


def prior_hat_blocks(blocks, jac, camera, dc):
    """H (K, 2, 2) = a·Q·aᵀ of prior entries whose rows a = jac (K, 2, dc + dg) touch one camera
    (``camera`` (K,)) and the globals, in the coordinates of ``blocks``."""
    dg = jac.shape[2] - dc
    q = np.empty((len(camera), dc + dg, dc + dg))
    q[:, :dc, :dc] = blocks.pair(camera, camera)
    if dg:
        q[:, :dc, dc:] = blocks.cg[camera]
        q[:, dc:, :dc] = np.swapaxes(blocks.cg[camera], 1, 2)
        q[:, dc:, dc:] = blocks.gg
    return np.matmul(jac, np.matmul(q, np.swapaxes(jac, 1, 2)))
