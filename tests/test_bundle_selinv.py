"""The statistics of big blocks: the selected inverse (estimate/bundle/selinv) against a dense
inverse, the redundancy numbers and the photos' and points' covariances of the selected path
against their definitions on the dense normal matrix, the sparse Cholesky against SuperLU, and
the solver's threads."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
from helpers import problem_from_sim

from dgeo_graph.datasets.lab_images import simulate_lab_images
from dgeo_graph.errors import InputError
from dgeo_graph.estimate.bundle import covariance, integrated
from dgeo_graph.estimate.bundle.covariance import NormalSystem
from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle
from dgeo_graph.estimate.bundle.linsolve import SparseCholesky, cholmod
from dgeo_graph.estimate.bundle.selinv import SelectedInverse
from dgeo_graph.estimate.bundle.start import start_values

METHODS = ["cholmod", "superlu"] if cholmod() is not None else ["superlu"]


def _block_sparse_spd(rng, blocks=30, b=6, density=0.12):
    """A random symmetric positive definite matrix of b × b blocks, about ``density`` of them non-zero."""
    mask = rng.uniform(size=(blocks, blocks)) < density
    mask = mask | mask.T | np.eye(blocks, dtype=bool)
    dense = np.zeros((blocks * b, blocks * b))
    for i, j in zip(*np.nonzero(np.triu(mask))):
        block = rng.normal(size=(b, b))
        dense[i * b : (i + 1) * b, j * b : (j + 1) * b] = block
        dense[j * b : (j + 1) * b, i * b : (i + 1) * b] = block.T
    dense = 0.5 * (dense + dense.T)
    dense += np.eye(len(dense)) * (np.abs(dense).sum(axis=1).max() + 1.0)
    return dense, mask


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("b", [1, 3, 6])
def test_selected_inverse_blocks_equal_the_dense_inverse(method, b):
    dense, mask = _block_sparse_spd(np.random.default_rng(b), b=b)
    selected = SelectedInverse(scipy.sparse.csc_matrix(dense), b, method)
    assert selected.ok
    inverse = np.linalg.inv(dense)
    i, j = np.nonzero(mask)  # every coupled pair, both orders
    want = np.stack([inverse[x * b : (x + 1) * b, y * b : (y + 1) * b] for x, y in zip(i, j)])
    np.testing.assert_allclose(selected.blocks(i, j), want, rtol=0, atol=1e-12 * np.abs(inverse).max())


def test_without_cholmod_big_matrices_are_solved_column_by_column(monkeypatch):
    from dgeo_graph.estimate.bundle import selinv

    monkeypatch.setattr(selinv, "DENSE_FALLBACK_LIMIT", 10)
    monkeypatch.setattr(selinv, "SOLVE_BATCH", 13)  # batches that do not divide the columns
    dense, mask = _block_sparse_spd(np.random.default_rng(12))
    selected = SelectedInverse(scipy.sparse.csc_matrix(dense), 6, "superlu")
    inverse = np.linalg.inv(dense)
    i, j = np.nonzero(mask)
    want = np.stack([inverse[x * 6 : (x + 1) * 6, y * 6 : (y + 1) * 6] for x, y in zip(i, j)])
    np.testing.assert_allclose(selected.blocks(i, j), want, rtol=0, atol=1e-12 * np.abs(inverse).max())
    rhs = np.ones(len(dense))
    np.testing.assert_allclose(selected.solve(rhs), inverse @ rhs, rtol=1e-10)


@pytest.mark.parametrize("method", METHODS)
def test_selected_inverse_refuses_an_indefinite_matrix(method):
    dense, _ = _block_sparse_spd(np.random.default_rng(7))
    dense[0, 0] = -1.0
    assert not SelectedInverse(scipy.sparse.csc_matrix(dense), 6, method).ok


def test_sparse_cholesky_solves_like_dense_and_refuses_indefinite():
    dense, _ = _block_sparse_spd(np.random.default_rng(8))
    rhs = np.random.default_rng(9).normal(size=(len(dense), 2))
    for method in METHODS:
        chol = SparseCholesky(method)
        for scale in (1.0, 2.0):  # the second factorisation reuses the analysis of the first
            x = chol.factor(scipy.sparse.csc_matrix(dense * scale)).solve(rhs)
            np.testing.assert_allclose(x, np.linalg.solve(dense * scale, rhs), rtol=1e-10, atol=1e-12)
        bad = dense.copy()
        bad[0, 0] = -1.0
        assert chol.factor(scipy.sparse.csc_matrix(bad)) is None


def _selected_path(monkeypatch, control_sigma=None, seed=2):
    """The lab block adjusted with the selected-inverse statistics forced (EIGEN_LIMIT 0)."""
    monkeypatch.setattr(covariance, "EIGEN_LIMIT", 0)
    prob = problem_from_sim(simulate_lab_images(np.random.default_rng(seed)), control_sigma=control_sigma)
    graph = integrated._Graph(prob, start_values(prob))
    cams, pts, glob, info = integrated._solve(graph, prob, BundleOptions())
    return prob, graph, (cams, pts, glob), info


@pytest.mark.parametrize("control_sigma", [None, (0.0, 0.0, 0.0)])
def test_selected_path_redundancy_numbers_equal_their_definition(monkeypatch, control_sigma):
    """r = diag(I − J (JᵀJ)⁻¹ Jᵀ) of the whole dense system for the image observations (tie,
    weighted and fixed control), and all redundancy numbers (images + priors) sum to the redundancy."""
    prob, graph, values, info = _selected_path(monkeypatch, control_sigma)
    res = adjust_bundle(prob)
    assert res.normalised_residuals is not None and not any("skipped" in w for w in res.warnings)
    normal = NormalSystem(graph.model, graph.observed().T, *values, graph.priors)
    j = np.hstack([normal.j_r.toarray(), normal.j_p.toarray()])
    hat = j @ np.linalg.solve(j.T @ j, j.T)
    first = {int(graph.obs_of_row[k]): 2 * k for k in np.flatnonzero(~graph.is_pseudo)}
    if graph.fixed is not None:
        start = normal.prior_slices[-1][0]
        first.update({int(o): start + 2 * k for k, o in enumerate(graph.sv.fixed_obs)})
    order = sorted(first)
    dense = np.array([[1 - hat[first[o], first[o]], 1 - hat[first[o] + 1, first[o] + 1]] for o in order])
    np.testing.assert_array_equal(res.observation_index, order)
    np.testing.assert_allclose(res.redundancy_numbers, dense, rtol=0, atol=1e-9)
    padding = np.count_nonzero(~j.any(axis=1))  # the zero second row of each control point's z pseudo-observation
    assert np.trace(np.eye(len(hat)) - hat) - padding == pytest.approx(res.redundancy, abs=1e-6)


def test_selected_path_hat_blocks_equal_the_point_by_point_loop(monkeypatch):
    prob, graph, values, info = _selected_path(monkeypatch, seed=4)
    normal = NormalSystem(graph.model, graph.observed().T, *values, graph.priors, info["linearization"])
    normal.check_points(list(prob.point_ids))
    normal.check_determinacy(str)
    rows = np.flatnonzero(~graph.is_pseudo)
    fixed = np.zeros(0, np.int64)
    if graph.fixed is not None:
        fixed = [s for s in normal.prior_slices if s[2] == 2][-1][0] + 2 * np.arange(len(graph.sv.fixed_obs))
    group = np.concatenate([graph.model.point_index[rows], -1 - prob.obs_point[graph.sv.fixed_obs]])
    selected = normal.hat_blocks(rows, fixed, group)
    loop = normal._hat_blocks_dense(rows, fixed, group)
    np.testing.assert_allclose(selected, loop, rtol=0, atol=1e-10)


@pytest.mark.parametrize("limit", [covariance.EIGEN_LIMIT, 0])
def test_photo_and_point_covariances_are_blocks_of_the_inverse_normal_matrix(monkeypatch, limit):
    """The dense path's and the selected path's covariances of the photos' [w, t] and the
    points = the diagonal blocks of (JᵀJ)⁻¹ of the whole system, from the LM's linearisation
    (Jacobi-scaled) too."""
    prob, graph, values, info = _selected_path(monkeypatch)
    monkeypatch.setattr(covariance, "EIGEN_LIMIT", limit)
    fresh = NormalSystem(graph.model, graph.observed().T, *values, graph.priors)
    j = np.hstack([fresh.j_r.toarray(), fresh.j_p.toarray()])
    inverse = np.linalg.inv(j.T @ j)
    c, p, size = len(values[0]), len(values[1]), fresh.size
    photos_want = np.stack([inverse[6 * k : 6 * k + 6, 6 * k : 6 * k + 6] for k in range(c)])
    points_want = np.stack([inverse[size + 3 * k : size + 3 * k + 3, size + 3 * k : size + 3 * k + 3] for k in range(p)])
    for normal in (fresh, NormalSystem(graph.model, graph.observed().T, *values, graph.priors, info["linearization"])):
        normal.check_points(list(prob.point_ids))
        normal.check_determinacy(str)
        photos, _, points = normal.covariances()
        np.testing.assert_allclose(photos, photos_want, rtol=1e-7, atol=1e-7 * np.abs(photos_want).max())
        np.testing.assert_allclose(points, points_want, rtol=1e-7, atol=1e-7 * np.abs(points_want).max())


def test_threads_give_the_one_thread_solution():
    """The sparse LM on two threads: the products are the one thread's, only BLAS's order in
    the factorisation may move the last digits."""
    from helpers import synthetic_block

    from dgeo_graph.estimate.bundle.models import PinholePoseModel
    from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle

    rng = np.random.default_rng(11)
    b = synthetic_block(rng, num_cameras=90, num_points=3000)
    start = b["cameras"] + rng.normal(0, 1e-3, b["cameras"].shape)
    observed = b["observed"] + rng.normal(0, 0.5, b["observed"].shape)
    args = (PinholePoseModel(b["intrinsics"]), start, b["points"], b["camera_index"], b["point_index"], observed)
    results = [solve_bundle(*args, options=SolverOptions(linear_solver="sparse", threads=threads)) for threads in (1, 2, 1)]
    one, two, again = results
    assert one.final_cost == again.final_cost and np.array_equal(one.cameras, again.cameras)
    assert two.final_cost == pytest.approx(one.final_cost, rel=1e-10)
    np.testing.assert_allclose(two.cameras, one.cameras, rtol=0, atol=1e-8)


def test_setting_threads_is_a_whole_number_of_at_least_one():
    from dgeo_graph.project.settings import resolve

    assert resolve({}, {"threads": 3}).threads == 3
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(InputError, match="'threads'"):
            resolve({}, {"threads": bad})


def test_the_rigs_precision_and_redundancy_numbers_on_the_selected_path(monkeypatch):
    """The oblique rig (five cameras, their e and l free): the selected path's covariances of
    the photos and points and the redundancy numbers equal the dense path's."""
    from dgeo_graph.datasets.oblique import oblique_problem, simulate_oblique

    problem = oblique_problem(simulate_oblique(np.random.default_rng(500)))
    options = BundleOptions(precision=True, points_precision=True)
    dense = adjust_bundle(problem, options)
    monkeypatch.setattr(covariance, "EIGEN_LIMIT", 0)
    selected = adjust_bundle(problem, options)
    assert "selected inversion" in selected.precision.method and "dense inverse" in dense.precision.method
    for name in ("position_cov", "rotation_cov", "point_cov"):
        want, got = getattr(dense.precision, name), getattr(selected.precision, name)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.nanmax(np.abs(want)))
    np.testing.assert_allclose(selected.redundancy_numbers, dense.redundancy_numbers, rtol=0, atol=1e-10)


def test_hat_blocks_of_globals_mapped_through_the_cameras_equal_the_per_observation_formulas(monkeypatch):
    """Fg_j = Fc_j·M_c (the boresight and lever arm): the folded camera blocks Q̂ of
    redundancy._mapped_hat_blocks give the H and M of the general formulas with Fg per observation."""
    from dgeo_graph.estimate.bundle import redundancy
    from dgeo_graph.estimate.bundle.reduced import Cholesky3, GlobalMap

    prob, graph, values, info = _selected_path(monkeypatch, seed=4)
    normal = NormalSystem(graph.model, graph.observed().T, *values, graph.priors, info["linearization"])
    normal.check_points(list(prob.point_ids))
    normal.check_determinacy(str)
    assert isinstance(normal._fg, GlobalMap)
    st, ee = normal.structure, normal._ee
    blocks, _ = normal._inverse_blocks()
    v = Cholesky3(*ee)
    fg = redundancy.per_camera(st, normal._fc, normal._fg.m)
    h_mapped, m_mapped = redundancy.hat_and_point_blocks(st, blocks, normal._fc, normal._fg, normal._e, v)
    h_rows, m_rows = redundancy.hat_and_point_blocks(st, blocks, normal._fc, fg, normal._e, v)
    np.testing.assert_allclose(h_mapped, h_rows, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m_mapped, m_rows, rtol=1e-10, atol=1e-12 * np.abs(m_rows).max())


def _bench_bundle():
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("bench_bundle", Path(__file__).resolve().parent.parent / "scripts" / "bench_bundle.py")
    module = sys.modules.get(spec.name)
    if module is None:
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # its dataclasses look their module up
        spec.loader.exec_module(module)
    return module


def test_statistics_just_above_the_dense_cut_off_equal_the_dense_inverses(monkeypatch):
    """An aerial block of 1 236 reduced variables (above covariance.EIGEN_LIMIT: the selected
    inverse, the folded camera blocks, the supernodal recurrences) against the same adjustment
    with the dense inverse of the reduced normal matrix and the point-by-point hat blocks: the
    redundancy numbers to 1e-12, the normalised residuals as far as r's rounding carries
    (δw/w = −δr/2r), the photos' and points' covariances to 1e-10 relative."""
    bench = _bench_bundle()
    problem = bench.aerial_problem(bench.aerial_simulation(n_photos=205, n_observations=12_300, seed=5))
    options = BundleOptions(precision=True, points_precision=True)
    selected = adjust_bundle(problem, options)
    assert 6 * len(problem.photo_ids) + 6 > covariance.EIGEN_LIMIT
    monkeypatch.setattr(covariance, "EIGEN_LIMIT", 10**6)
    dense = adjust_bundle(problem, options)
    assert "selected inversion" in selected.precision.method and "dense inverse" in dense.precision.method
    assert selected.chi2 == dense.chi2 and selected.normalised_residuals is not None
    r, w = dense.redundancy_numbers, dense.normalised_residuals
    np.testing.assert_allclose(selected.redundancy_numbers, r, rtol=0, atol=1e-12)
    assert np.all(np.abs(selected.normalised_residuals - w) <= 1e-12 * np.abs(w) / np.maximum(r, 1e-10) + 1e-12)
    for name in ("position_cov", "rotation_cov", "point_cov"):
        want, got = getattr(dense.precision, name), getattr(selected.precision, name)
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.nanmax(np.abs(want)))


@pytest.mark.parametrize("ragged", [False, True])
def test_the_factors_blocks_hold_its_entries_whatever_its_columns_pattern(ragged):
    """SelectedInverse._blocks_of on a lower-triangular pattern of 3 × 3 blocks: the fast slot
    (the rank in the column) when every scalar column of a block holds all its block rows, the
    searched one when one does not (``ragged``); each block equal to the dense L's."""
    b, nb = 3, 5
    rng = np.random.default_rng(7)
    dense = np.zeros((nb * b, nb * b))
    coupled = [(0, 0), (1, 0), (3, 0), (1, 1), (3, 1), (2, 2), (4, 2), (3, 3), (4, 3), (4, 4)]
    for i, j in coupled:
        block = rng.normal(size=(b, b)) + (5 * np.eye(b) if i == j else 0)
        dense[i * b : (i + 1) * b, j * b : (j + 1) * b] = np.tril(block) if i == j else block
    if ragged:
        dense[1 * b : 2 * b, 0] = 0.0  # the first column of block 0 lacks block row 1 (its last column has it)
    lower = scipy.sparse.csc_matrix(dense)
    selected = SelectedInverse.__new__(SelectedInverse)
    selected.b, selected.nb = b, nb
    selected._blocks_of(lower)
    keys = [j * nb + i for i, j in sorted(coupled, key=lambda ij: (ij[1], ij[0]))]
    np.testing.assert_array_equal(selected._keys, keys)
    for k, key in enumerate(selected._keys):
        j, i = divmod(int(key), nb)
        np.testing.assert_array_equal(selected._lb[k], dense[i * b : (i + 1) * b, j * b : (j + 1) * b])


def test_the_factors_blocks_are_read_with_little_memory_beside_it():
    """SelectedInverse._blocks_of holds its per-entry arrays as int32 (only the block keys are
    int64): numpy's traced peak while it reads a factor of a 20 × 20 grid of 6 × 6 blocks stays
    under 30 bytes per entry of L beside the blocks it keeps (int64 throughout: 44.5 here). The
    blocks are those of the dense L."""
    import tracemalloc

    b, side = 6, 20
    nb = side * side
    rng = np.random.default_rng(3)
    rows, cols = [], []
    for i in range(nb):
        for j in range(nb):
            (yi, xi), (yj, xj) = divmod(i, side), divmod(j, side)
            if abs(yi - yj) <= 1 and abs(xi - xj) <= 1:
                rows.append(i), cols.append(j)
    graph = scipy.sparse.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(nb, nb))
    a = scipy.sparse.kron(graph, np.ones((b, b))).tocsc()
    a.data = rng.normal(size=a.nnz) * 0.1
    a = (a + a.T + 40 * scipy.sparse.identity(nb * b)).tocsc()  # symmetric, diagonally dominant
    selected = SelectedInverse(a, b)
    lower = scipy.sparse.csc_matrix(selected._factor.L())
    tracemalloc.start()
    selected._blocks_of(lower)
    held, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    kept = selected._lb.nbytes + selected._keys.nbytes + selected._rows.nbytes + selected._ptr.nbytes
    assert (peak - kept) / lower.nnz < 30  # 16.5 now
    dense = lower.toarray()
    for k in range(0, len(selected._keys), 97):
        j, i = divmod(int(selected._keys[k]), nb)
        np.testing.assert_array_equal(selected._lb[k], dense[i * b : (i + 1) * b, j * b : (j + 1) * b])
