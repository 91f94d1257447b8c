"""The bundle solver's work in chunks of observations (estimate/bundle/_observations,
_kernels.eliminate_points): the Schur step made chunk by chunk, with Zc held in a ring of a
few observations, equals the one-chunk step and the dense Schur complement; the solver
takes the same steps to the same cost whatever the chunk and batch sizes."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import dense_jacobian, strip_block

from dgeo_graph.estimate.bundle import _kernels, _observations
from dgeo_graph.estimate.bundle.models import PinholePoseModel, PosePrior
from dgeo_graph.estimate.bundle.reduced import Cholesky3, GlobalMap, ReducedStructure
from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle

_PAIRS3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _banded(rng, num_cameras=40, per_camera=4, dc=6, dg=0):
    """Observations sorted by camera of points each seen by 2–4 consecutive cameras (a strip:
    the camera graph is banded), random blocks Fc (N, 2, dc), Fg (N, 2, dg), E (2, 3, N), r (N, 2)."""
    cams, pts = [], []
    for p in range((num_cameras - 3) * per_camera):
        first = p // per_camera
        seen = np.arange(first, first + rng.integers(2, 5))
        cams += seen.tolist()
        pts += [p] * len(seen)
    order = np.argsort(cams, kind="stable")
    cam, pt = np.asarray(cams)[order], np.asarray(pts)[order]
    n = len(cam)
    return cam, pt, rng.normal(size=(n, 2, dc)), rng.normal(size=(n, 2, dg)), rng.normal(size=(2, 3, n)), rng.normal(size=(n, 2))


def _structure(monkeypatch, cam, pt, num_cameras, num_points, dc, dg, chunk, batch):
    """A ReducedStructure whose chunks hold ~``chunk`` observations and whose pair batches
    ``batch`` pairs (the defaults are far larger than these problems)."""
    monkeypatch.setattr(_kernels, "PAIR_BATCH", batch)
    monkeypatch.setattr(_observations, "CHUNK", chunk)
    return ReducedStructure(cam, pt, num_cameras, num_points, dc, dg, "sparse")


def _dense_schur(cam, pt, fc, fg, e, r, d_r, d_p, num_cameras, num_points):
    """S and its right-hand side from the full normal matrix JᵀJ + D² (points eliminated densely)."""
    j, size = dense_jacobian(cam, pt, fc, fg, e, num_cameras, num_points)
    normal = j.T @ j + np.diag(np.r_[d_r, d_p.T.ravel()])
    g = j.T @ r.ravel()
    n_rp, n_pp = normal[:size, size:], normal[size:, size:]
    return normal[:size, :size] - n_rp @ np.linalg.solve(n_pp, n_rp.T), -g[:size] + n_rp @ np.linalg.solve(n_pp, g[size:])


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("dg, mapped", [(0, False), (6, True), (4, False)])
def test_chunked_schur_step_equals_the_one_chunk_step_and_the_dense_schur_complement(monkeypatch, dg, mapped, threads):
    rng = np.random.default_rng(21 + dg)
    num_cameras, dc = 40, 6
    cam, pt, fc, fg, e, r = _banded(rng, num_cameras, 4, dc, dg)
    num_points, n = int(pt.max()) + 1, len(cam)
    given = fg if dg else None
    if mapped:
        m = rng.normal(size=(num_cameras, dc, dg))
        fg = fc @ m[cam]
        given = GlobalMap(m)
    d_p = rng.uniform(0.1, 1.0, (3, num_points))
    ee = np.stack([np.bincount(pt, weights=e[0, a] * e[0, b] + e[1, a] * e[1, b], minlength=num_points) for a, b in _PAIRS3])
    grad_p = np.stack([np.bincount(pt, weights=e[0, i] * r[:, 0] + e[1, i] * r[:, 1], minlength=num_points) for i in range(3)])
    v = Cholesky3(ee[0] + d_p[0], ee[1], ee[2], ee[3] + d_p[1], ee[4], ee[5] + d_p[2])

    results = []
    for chunk, batch in ((10**9, 10**9), (7, 8)):
        st = _structure(monkeypatch, cam, pt, num_cameras, num_points, dc, dg, chunk, batch)
        st.workers = _kernels.Workers(threads)
        try:
            ztz, pairs, ztu = st.eliminate(v, e, fc, given, grad_p)
            d_r = np.linspace(0.2, 0.9, st.size)
            s = st.assemble(st.normal(fc, given) - ztz, pairs, d_r).toarray()
            results.append((st, ztz, pairs.copy(), ztu, s, d_r))
        finally:
            st.workers.close()
    (one, ztz1, pairs1, ztu1, s1, d_r), (many, ztz2, pairs2, ztu2, s2, _) = results
    assert len(one.chunks) == 1 and len(many.chunks) > 20
    if not dg or mapped:  # the ring of Zc is a small part of the observations, so it wraps round
        assert _kernels.window_rows(many, threads) < n / 4
    for a, b in ((ztz1.cc, ztz2.cc), (ztz1.cg, ztz2.cg), (ztz1.gg, ztz2.gg), (pairs1, pairs2), (ztu1, ztu2), (s1, s2)):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12 * max(1.0, np.abs(a).max(initial=0.0)))
    schur, rhs = _dense_schur(cam, pt, fc, fg, e, r, d_r, d_p, num_cameras, num_points)
    np.testing.assert_allclose(s2, schur, rtol=0, atol=1e-11 * np.abs(schur).max())
    np.testing.assert_allclose(ztu2 - many.gradient(fc, given, r), rhs, rtol=0, atol=1e-11 * np.abs(rhs).max())


def test_observation_chunks_end_at_camera_boundaries():
    starts = np.array([0, 0, 3, 10, 10, 30, 31])  # cameras 0 and 3 unobserved; camera 4 has 20
    chunks = _observations.observation_chunks(starts, 40, 5)
    assert chunks[0] == (0, 3) and chunks[-1][1] == 40
    assert all(a[1] == b[0] for a, b in zip(chunks[:-1], chunks[1:]))
    assert {e for _, e in chunks} <= {3, 10, 30, 31, 40} and (10, 30) in chunks


@pytest.mark.parametrize("threads", [1, 2])
def test_the_solver_takes_the_same_steps_in_small_chunks(monkeypatch, threads):
    """60-camera strip on the sparse path, perturbed start: chunks of ~40 observations and
    pair batches of 16 (the ring of Zc wraps many times) against one chunk and one batch."""
    rng = np.random.default_rng(5)
    cameras, points, intrinsics, ci, pi, observed = strip_block(rng, 60)
    cameras0 = cameras + np.hstack([rng.normal(0, 1e-3, (60, 3)), rng.normal(0, 0.05, (60, 3))])
    points0 = points + rng.normal(0, 0.05, points.shape)
    gauge = PosePrior(np.arange(3), cameras[:3], np.eye(6) / 1e-3)
    options = SolverOptions(linear_solver="sparse", threads=threads)
    runs = []
    for chunk, batch in ((10**9, 10**9), (40, 16)):
        monkeypatch.setattr(_kernels, "PAIR_BATCH", batch)
        monkeypatch.setattr(_observations, "CHUNK", chunk)
        runs.append(solve_bundle(PinholePoseModel(intrinsics), cameras0, points0, ci, pi, observed, priors=[gauge], options=options))
    one, many = runs
    assert one.iterations == many.iterations > 3 and one.termination == many.termination
    assert many.final_cost == pytest.approx(one.final_cost, rel=1e-12, abs=0)
    np.testing.assert_allclose(many.cost_history, one.cost_history, rtol=1e-12)
    np.testing.assert_allclose(many.cameras, one.cameras, rtol=0, atol=1e-9)
    np.testing.assert_allclose(many.points, one.points, rtol=0, atol=1e-9)
    assert many.final_cost < 0.01 * one.initial_cost


class _Recording(PinholePoseModel):
    """PinholePoseModel that records how many observations each call gets."""

    def __init__(self, intrinsics, chunkable):
        super().__init__(intrinsics)
        self.chunkable, self.calls = chunkable, []

    def project(self, cameras, points, globals_, camera_index, point_index, **kw):
        self.calls.append(len(camera_index))
        return super().project(cameras, points, globals_, camera_index, point_index, **kw)

    def linearize(self, cameras, points, globals_, camera_index, point_index, **kw):
        self.calls.append(len(camera_index))
        return super().linearize(cameras, points, globals_, camera_index, point_index, **kw)


def test_a_model_that_is_not_chunkable_sees_every_observation_at_once(monkeypatch):
    """A model holding per-observation data (as the integrated bundle's) is called on all the
    observations; a ``chunkable`` one on chunks, to the same cost."""
    rng = np.random.default_rng(8)
    cameras, points, intrinsics, ci, pi, observed = strip_block(rng, 30)
    monkeypatch.setattr(_observations, "CHUNK", 50)
    gauge = PosePrior(np.arange(3), cameras[:3], np.eye(6) / 1e-3)
    whole, chunked = _Recording(intrinsics, False), _Recording(intrinsics, True)
    runs = [solve_bundle(m, cameras, points + 0.01, ci, pi, observed, priors=[gauge], options=SolverOptions(linear_solver="sparse")) for m in (whole, chunked)]
    n = len(ci)
    assert set(whole.calls[1:]) == {n}  # the first call is the depth check on the caller's order
    assert max(chunked.calls[1:]) < n / 10
    assert runs[1].final_cost == pytest.approx(runs[0].final_cost, rel=1e-12, abs=0) and runs[0].iterations == runs[1].iterations


def test_the_integrated_models_chunks_equal_its_whole_call():
    """IntegratedModel (whitening with off-diagonal terms, pseudo rows of weighted control, a
    GNSS-bias padding of the globals) called on chunks of observations with their ``rows``
    gives the whole call's values bit for bit; a chunk passed with the wrong rows is refused."""
    from dgeo_graph.estimate.bundle.priors import IntegratedModel

    rng = np.random.default_rng(11)
    cameras, points, intrinsics, ci, pi, _ = strip_block(rng, 12)
    n = len(ci)
    w = np.eye(2) + rng.normal(0, 0.2, (n, 2, 2))
    pseudo = np.zeros(n, bool)
    pseudo[rng.choice(n, 9, replace=False)] = True
    model = IntegratedModel(intrinsics, ci, pi, w, pseudo, [0.01, -0.02, 0.03, 0.1, 0.2, -0.3], [0, 1, 2, 3, 4, 5], n_extra=3)
    model.pseudo_rows[:] = rng.normal(size=(9, 2, 3))
    assert model.chunkable and model.chunk_rows
    args = (cameras, points, [0.01, -0.02, 0.03, 0.1, 0.2, -0.3, 0.0, 0.0, 0.0])
    whole_p, whole_l = model.project(*args, ci, pi), model.linearize(*args, ci, pi)
    rotations = model.camera_rotations(cameras)
    bounds = [0, 7, 30, 31, n // 2, n]
    for s, e in zip(bounds[:-1], bounds[1:]):
        part_p = model.project(*args, ci[s:e], pi[s:e], rotations=rotations, rows=(s, e))
        part_l = model.linearize(*args, ci[s:e], pi[s:e], rows=(s, e))
        for mine, whole in zip(part_p, whole_p):
            np.testing.assert_array_equal(mine, whole[..., s:e])
        for mine, whole in zip(part_l, whole_l):
            np.testing.assert_array_equal(mine, whole[..., s:e])
    with pytest.raises(ValueError, match="model's order"):
        model.project(*args, ci[7:30], pi[7:30], rows=(8, 31))


@pytest.mark.parametrize("selected", [False, True])
def test_the_integrated_bundle_runs_in_chunks_to_the_same_bits(monkeypatch, selected):
    """adjust_bundle (boresight, lever arm, weighted control: pseudo rows) with chunks of ~40
    observations against one chunk: the same iterations, parameters, σ and redundancy numbers,
    bit for bit, and the model called on chunks; ``selected``: the statistics by the selected
    inverse (covariance.EIGEN_LIMIT 0), whose hat blocks run chunk by chunk too."""
    from dgeo_graph.estimate.bundle import covariance

    if selected:
        monkeypatch.setattr(covariance, "EIGEN_LIMIT", 0)
    from helpers import problem_from_sim

    from dgeo_graph.datasets.lab_images import simulate_lab_images
    from dgeo_graph.estimate.bundle.integrated import adjust_bundle
    from dgeo_graph.estimate.bundle.priors import IntegratedModel

    problem = problem_from_sim(simulate_lab_images(np.random.default_rng(2)), control_sigma=(5e-4, 5e-4, 5e-4))
    calls = []
    inner = IntegratedModel.linearize

    def counted(self, *args, rows=None, **kw):
        calls.append(len(args[3]))
        return inner(self, *args, rows=rows, **kw)

    monkeypatch.setattr(IntegratedModel, "linearize", counted)
    runs = []
    for chunk in (10**9, 40):
        monkeypatch.setattr(_observations, "CHUNK", chunk)
        calls.clear()
        runs.append(adjust_bundle(problem))
        sizes = list(calls)
    one, many = runs
    assert sum(k <= 60 for k in sizes) > 10  # the solver's calls are on chunks
    assert one.iterations_total == many.iterations_total
    for key in ("misalignment", "lever_arm", "misalignment_cov", "lever_arm_cov", "redundancy_numbers", "normalised_residuals"):
        a, b = getattr(one, key, None), getattr(many, key, None)
        if a is not None:
            np.testing.assert_array_equal(np.asarray(b), np.asarray(a))
    assert many.s0 == one.s0
