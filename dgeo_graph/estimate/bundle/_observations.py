"""The solver's per-observation work in chunks of observations (:mod:`.schur`).

The model's projection and Jacobians, and the products that only read one observation at a
time, run over chunks of about :data:`CHUNK` observations (whole cameras: the observations
are sorted by camera), written into the few arrays that must hold every observation (the
residuals, the scaled Jacobian blocks). The temporaries are then a chunk's, not the whole
block's: at 483 650 observations the model's Jacobian temporaries alone were ≈ 190 MB.
Every value is the one the whole-block computation gives (element-wise arithmetic, and the
sums over observations still run over whole rows or whole cameras).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CHUNK", "observation_chunks", "residuals", "jacobians", "row_point_sums", "gathered_camera_products", "jacobi_scale"]

#: observations per chunk (whole cameras; a camera with more observations is one chunk)
CHUNK = 32_768


def observation_chunks(camera_starts: np.ndarray, n: int, size: int | None = None) -> list:
    """(start, end) ranges covering observations 0..n, each ending at a camera boundary
    (``camera_starts``: the first observation of every camera, sorted) and about ``size``
    long (default :data:`CHUNK`; a camera with more observations is one range of its own)."""
    size = CHUNK if size is None else size
    bounds = np.unique(np.concatenate([np.asarray(camera_starts, dtype=np.int64), [0, n]]))
    bounds = bounds[bounds <= n]
    out, start = [], 0
    while start < n:
        i = int(np.searchsorted(bounds, start + max(1, int(size)), side="right")) - 1
        end = int(bounds[i]) if bounds[i] > start else int(bounds[np.searchsorted(bounds, start, side="right")])
        out.append((start, end))
        start = end
    return out


def _tables(model, cameras, points, chunks):
    """(cameras, points, keyword arguments) for the model's calls on ``chunks``: the points
    Fortran-ordered (the model's gathers read them as (3, P) rows without a copy per chunk);
    for a model with ``camera_rotations`` over several chunks, that table made once and the
    cameras Fortran-ordered too (the rotation matrices were 0.5 ms per chunk made there)."""
    points = np.asfortranarray(points)
    get = getattr(model, "camera_rotations", None)
    if get is None or len(chunks) < 2:
        return cameras, points, {}
    return np.asfortranarray(cameras), points, {"rotations": get(cameras)}


def _call_options(model, s, e, tables) -> dict:
    """The keyword arguments of the model's call on observations s..e: ``tables`` and, for a
    model with per-observation rows of its own (``chunk_rows``, as the integrated bundle's
    whitening), the chunk's ``rows`` (s, e)."""
    return {**tables, "rows": (s, e)} if getattr(model, "chunk_rows", False) else tables


def residuals(model, cameras, points, globals_, camera_index, point_index, observed, chunks) -> np.ndarray:
    """Predicted minus observed pixels (2, N), the model run chunk by chunk; ``observed`` (2, N)."""
    r = np.empty(observed.shape)
    cameras, points, tables = _tables(model, cameras, points, chunks)
    for s, e in chunks:
        pixels, _ = model.project(cameras, points, globals_, camera_index[s:e], point_index[s:e], **_call_options(model, s, e, tables))
        np.subtract(pixels, observed[:, s:e], out=r[:, s:e])
    return r


def jacobians(model, cameras, points, globals_, camera_index, point_index, chunks, dg: int, scale=None, global_squares=None):
    """The observations' Jacobian blocks Fc (N, 2, dc), E (2, 3, N) and Fg (N, 2, dg) or None
    (``dg`` 0: not kept), each column times its scale when ``scale`` = (per camera (dc, C), per
    point (3, P), global (dg,)) is given, else as the model gives them; the model run chunk by
    chunk. ``global_squares`` (dg', N), if given, receives the model's J_global² summed over the
    two rows (its global Jacobian, also where ``dg`` is 0 because a map replaces it)."""
    n, dc = len(camera_index), model.camera_dim
    fc, e = np.empty((n, 2, dc)), np.empty((2, 3, n))
    fg = np.empty((n, 2, dg)) if dg else None
    cameras, points, tables = _tables(model, cameras, points, chunks)
    for s, t in chunks:
        _, _, jc, jp, jg = model.linearize(cameras, points, globals_, camera_index[s:t], point_index[s:t], **_call_options(model, s, t, tables))
        if scale is not None:
            jc = jc * np.take(scale[0], camera_index[s:t], axis=1)
            jp = jp * np.take(scale[1], point_index[s:t], axis=1)
            if fg is not None and jg is not None:
                jg = jg * scale[2][:, None]
        if global_squares is not None:
            np.add(jg[0] * jg[0], jg[1] * jg[1], out=global_squares[:, s:t])
        fc[s:t] = jc.transpose(2, 0, 1)
        e[:, :, s:t] = jp
        if fg is not None:
            fg[s:t] = 0.0 if jg is None else jg.transpose(2, 0, 1)
    return fc, e, fg


def row_point_sums(point_index: np.ndarray, rows, num_points: int) -> np.ndarray:
    """Σ per point of every row of ``rows`` (an iterable of (N,) per-observation values, made
    one at a time) -> (k, P), via bincount."""
    return np.stack([np.bincount(point_index, weights=row, minlength=num_points) for row in rows]).reshape(-1, num_points)


def gathered_camera_products(products, slices, chunks, a: np.ndarray, table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per observed camera Σ_{j∈c} A_jᵀ·table[index_j] with the gather made chunk by chunk:
    a (N, m, p); table (K, m) or (K, m, q); ``slices`` the cameras' observation ranges, in
    order; ``chunks`` observation ranges at camera boundaries; ``products(slices, a, b)`` the
    per-camera products of :func:`._kernels.camera_products`."""
    out = np.empty((len(slices), a.shape[2], *table.shape[2:]))
    starts = np.array([s for s, _ in slices], dtype=np.int64)
    for s, e in chunks:
        k0, k1 = int(np.searchsorted(starts, s)), int(np.searchsorted(starts, e))
        if k0 == k1:
            continue
        b = np.take(table, index[s:e], axis=0)
        out[k0:k1] = products([(c0 - s, c1 - s) for c0, c1 in slices[k0:k1]], a[s:e], b)
    return out


def jacobi_scale(st, fc, e, squares_g, priors, enabled: bool = True):
    """Ceres' column scaling 1/(1 + ‖column‖) of the first Jacobian (ones if not ``enabled``):
    (reduced (size,), points (3, P)); ``st`` the :class:`.reduced.ReducedStructure`; fc
    (N, 2, dc) and e (2, 3, N) unscaled, squares_g (dg, N) the global Jacobian's squares
    (:func:`jacobians`), priors [(columns, r, J)]."""
    starts = st.camera_starts[st.observed_cameras]
    if len(st.observed_cameras):
        per_camera = np.stack([np.add.reduceat(fc[:, 0, a] * fc[:, 0, a] + fc[:, 1, a] * fc[:, 1, a], starts) for a in range(st.dc)], axis=1)
    else:
        per_camera = np.zeros((0, st.dc))
    glob = np.sum(squares_g, axis=1) if st.dg else np.zeros(0)
    norm_r = st.reduced_vector(per_camera, glob)
    for cols, _, jac in priors:
        np.add.at(norm_r, cols, np.einsum("mki,mki->mi", jac, jac))
    norm_p = row_point_sums(st.point_index, (e[0, i] * e[0, i] + e[1, i] * e[1, i] for i in range(3)), st.num_points)
    if not enabled:
        return np.ones_like(norm_r), np.ones_like(norm_p)
    return 1.0 / (1.0 + np.sqrt(norm_r)), 1.0 / (1.0 + np.sqrt(norm_p))
