"""The reduced system's per-camera and per-camera-pair products (:mod:`.reduced`), in chunks
over a thread pool, into work buffers allocated once per problem.

Threads: numpy's take and BLAS's dot release the GIL, so chunks of cameras or of camera
pairs run side by side; each chunk writes its own rows of the output, and every product is
the one a single thread computes (the same bits on any number of threads). One thread runs
the chunks in order in the caller, as before there were threads.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["Workers", "camera_products", "pair_products", "chunks"]


class Workers:
    """Runs independent chunks of work on ``threads`` threads (a pool made on first use)."""

    def __init__(self, threads: int = 1):
        self.threads = max(1, int(threads))
        self._pool = None

    def run(self, work, parts) -> None:
        """``work(start, end)`` for every (start, end) of ``parts``."""
        if self.threads == 1 or len(parts) == 1:
            for start, end in parts:
                work(start, end)
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="dgeo-bundle")
        for future in [self._pool.submit(work, start, end) for start, end in parts]:
            future.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


def chunks(weights: np.ndarray, parts: int) -> list:
    """(start, end) of ``parts`` contiguous ranges of items with about equal total ``weights``."""
    n = len(weights)
    if parts <= 1 or n <= 1:
        return [(0, n)]
    total = np.cumsum(weights, dtype=np.float64)
    cuts = np.searchsorted(total, total[-1] * np.arange(1, parts) / parts)
    bounds = np.unique(np.concatenate([[0], np.clip(cuts, 0, n), [n]]))
    return list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))


def camera_products(slices, a: np.ndarray, b: np.ndarray, workers: Workers) -> np.ndarray:
    """Per observed camera Σ_{j∈c} A_jᵀB_j: a (N, m, p), b (N, m, q) -> (K, p, q); b (N, m) ->
    (K, p); ``slices`` the cameras' observation ranges [(start, end)]."""
    m, p = a.shape[1], a.shape[2]
    a2 = a.reshape(-1, p)
    b2 = b.reshape(-1) if b.ndim == 2 else b.reshape(-1, b.shape[2])
    out = np.empty((len(slices), p, *b2.shape[1:]))

    def work(k0, k1):
        for i in range(k0, k1):
            s, e = slices[i]
            np.dot(a2[m * s : m * e].T, b2[m * s : m * e], out=out[i])

    workers.run(work, chunks(np.array([e - s for s, e in slices]), workers.threads))
    return out


#: pairs gathered at a time by :func:`pair_products` (2 × 144 B each for dc = 6: 19 MB; it also sets the
#: ring of Zc of :func:`eliminate_points`, a batch being the widest stretch of it)
PAIR_BATCH = 65_536


def pair_batches(st):
    """The batches :func:`pair_products` gathers, made once per structure: (group bounds (B + 1,),
    per batch the first observation of its first camera (B,) and the running maximum of one
    past its pairs' last observation (B,)). A batch is the groups whose first pair starts in
    one stretch of :data:`PAIR_BATCH` pairs."""
    cached = st.__dict__.get("_pair_batches")
    if cached is None:
        starts, ends, groups = st.group_starts, st.group_ends, len(st.group_starts)
        if groups == 0:
            cached = (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64))
        else:
            bounds = np.searchsorted(starts, np.arange(0, int(ends[-1]), PAIR_BATCH))
            bounds = np.unique(np.concatenate([np.clip(bounds, 0, groups), [groups]]))
            lo = st.camera_starts[st.group_cameras[bounds[:-1], 0]]
            last = np.maximum.reduceat(st.pair_second, starts[bounds[:-1]]) + 1  # sorted by camera: the highest index is the last
            cached = (bounds, lo, np.maximum.accumulate(last))
        st.__dict__["_pair_batches"] = cached
    return cached


def pair_products(st, zc_rows: np.ndarray, workers: Workers, buffer, fill=None) -> np.ndarray:
    """Σ_{pairs in group} Zc_jᵀ Zc_k for every camera-pair group of ``st``: (G, dc, dc).

    zc_rows: row j = Zc_j (3 × dc) row-major, (N, 3dc); or a ring of fewer rows holding row
    j at j mod its length, which ``fill(end)`` completes up to observation ``end`` before
    each round of batches (:func:`eliminate_points`). ``buffer(name, shape)``
    gives the reused work arrays (the output, the rows of at most :data:`PAIR_BATCH` pairs per
    thread: at 6 384 photos all pairs' rows were 0.78 GB). The batches (:func:`pair_batches`)
    run in rounds of one per thread. One GEMM per camera pair: a single batched matmul over
    all pairs + reduceat was slower even with 9 452 groups of ~17 pairs (165 ms vs 44 ms,
    2 000-camera strip); gathering whole rows of a 2-D array with np.take was 2.5× faster
    than gathering (N, 3, dc) or the observation-last layout."""
    dc, threads = st.dc, workers.threads
    groups = len(st.group_starts)
    out = buffer("pair_out", (groups, dc, dc))
    if groups == 0:
        return out
    starts, ends = st.group_starts, st.group_ends
    bounds, _, reach = pair_batches(st)
    size = min(PAIR_BATCH, int(ends[-1]))

    def work(i0, i1):
        x, y = buffer(f"pair_x{i0 % threads}", (size, 3 * dc)), buffer(f"pair_y{i0 % threads}", (size, 3 * dc))
        for b0, b1 in zip(bounds[i0:i1].tolist(), bounds[i0 + 1 : i1 + 1].tolist()):
            p0, p1 = int(starts[b0]), int(ends[b1 - 1])
            if p1 - p0 > len(x):  # one group of more pairs than a batch
                x, y = np.empty((p1 - p0, 3 * dc)), np.empty((p1 - p0, 3 * dc))
            # mode "wrap": row j of the ring at j mod its length; and numpy buffers ``out`` in
            # the default mode "raise" (2.3 ms against 0.33 ms for Ladybug-49's 45 000 rows)
            np.take(zc_rows, st.pair_first[p0:p1], axis=0, out=x[: p1 - p0], mode="wrap")
            np.take(zc_rows, st.pair_second[p0:p1], axis=0, out=y[: p1 - p0], mode="wrap")
            x2, y2 = x.reshape(-1, dc), y.reshape(-1, dc)  # pair-major rows of 3: group g spans rows 3*(start − p0) ..
            for g, s, e in zip(range(b0, b1), (3 * (starts[b0:b1] - p0)).tolist(), (3 * (ends[b0:b1] - p0)).tolist()):
                np.dot(x2[s:e].T, y2[s:e], out=out[g])

    batches = len(bounds) - 1
    for i in range(0, batches, threads):
        j = min(i + threads, batches)
        if fill is not None:
            fill(int(reach[j - 1]))
        workers.run(work, [(k, k + 1) for k in range(i, j)])
    return out


def window_rows(st, threads: int) -> int:
    """Rows of the ring of Zc :func:`eliminate_points` needs: the widest round of batches
    (from its first camera's first observation to its reach) plus the longest chunk; at most N."""
    n = len(st.point_index)
    longest = max((e - s for s, e in st.chunks), default=0)
    _, lo, reach = pair_batches(st)
    if len(lo) == 0:
        return min(n, longest)
    first = np.arange(0, len(lo), max(1, threads))
    last = np.minimum(first + max(1, threads), len(lo)) - 1
    return int(min(n, np.max(reach[last] - lo[first]) + longest))


def eliminate_points(st, v, e, fc, fg, u_rows, workers: Workers, buffer):
    """Zc_j = L_p⁻¹·E_jᵀ·Fc_j chunk by chunk of observations (``st.chunks``) into a ring of
    :func:`window_rows` rows, each chunk's per-camera sums Σ Zcᵀ Zc and Σ Zcᵀ·u_{p_j} made as
    it is computed, the pair products (:func:`pair_products`) as the ring reaches their rows:
    Zc of every observation is never held at once (its rows are 144 B each for dc = 6; in an
    aerial block the ring is a few percent of them). ``fg`` (N, 2, dg) per-observation global
    blocks or None: then the ring is all N rows and L_p⁻¹·E_jᵀ·Fg_j (N, 3, dg) is made too.
    ``u_rows`` (P, 3) = (L⁻¹·g_p)ᵀ or None. Returns (cc (K, dc, dc), pairs (G, dc, dc), Σ Zcᵀu
    (K, dc) or None, Zc (N, 3, dc) when ``fg`` is given else None, L⁻¹EᵀFg or None).
    Every product is the one of the whole-block computation."""
    n, dc, slices = len(st.point_index), st.dc, st._slices
    rows = n if fg is not None else window_rows(st, workers.threads)
    ring = np.empty((rows, 3, dc))
    cc = np.empty((len(slices), dc, dc))
    ztu = np.empty((len(slices), dc)) if u_rows is not None else None
    zgo = np.empty((n, 3, fg.shape[2])) if fg is not None else None
    first_obs = np.array([s for s, _ in slices], dtype=np.int64)
    done = [0]  # chunks computed

    def fill(end):
        while done[0] < len(st.chunks) and st.chunks[done[0]][0] < end:
            s, t = st.chunks[done[0]]
            done[0] += 1
            y = v.solve_lower(e[:, :, s:t].transpose(1, 0, 2), st.point_index[s:t])  # (3, 2, n) = L⁻¹·E_jᵀ
            # one batched matmul of (n, 3, 2) by (n, 2, dc) was 2.6× faster than the observation-last products + transpose
            yt = np.ascontiguousarray(y.transpose(2, 0, 1))
            a, b = s % rows, (t - 1) % rows + 1
            zc = ring[a:b] if a < b else np.empty((t - s, 3, dc))
            np.matmul(yt, fc[s:t], out=zc)
            if zgo is not None:
                np.matmul(yt, fg[s:t], out=zgo[s:t])
            k0, k1 = int(np.searchsorted(first_obs, s)), int(np.searchsorted(first_obs, t))
            local = [(c0 - s, c1 - s) for c0, c1 in slices[k0:k1]]
            cc[k0:k1] = camera_products(local, zc, zc, workers)
            if ztu is not None:
                ztu[k0:k1] = camera_products(local, zc, np.take(u_rows, st.point_index[s:t], axis=0), workers)
            if a >= b:  # the chunk wraps round the ring's end
                ring[a:], ring[:b] = zc[: rows - a], zc[rows - a :]

    pairs = pair_products(st, ring.reshape(rows, -1), workers, buffer, fill)
    fill(n)
    return cc, pairs, ztu, (ring if fg is not None else None), zgo
