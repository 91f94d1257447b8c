"""The reduced camera system of dgeo_graph.estimate.bundle.reduced against the dense Schur
complement of the full normal matrix JᵀJ + D² on small random problems, with and without a
global block (its camera-global and global-global terms are kept out of the pair products)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import dense_jacobian

from dgeo_graph.estimate.bundle.reduced import Bordered, Cholesky3, GlobalMap, ReducedStructure

_PAIRS3 = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _random_problem(rng, num_cameras=6, num_points=14, dc=6, dg=4):
    """Observations sorted by camera (a point seen 2–4 times, one point twice by one camera),
    random blocks Fc (N, 2, dc), Fg (N, 2, dg), E (2, 3, N), residuals (N, 2)."""
    cams, pts = [], []
    for p in range(num_points):
        seen = rng.choice(num_cameras, size=rng.integers(2, 5), replace=False)
        cams += seen.tolist()
        pts += [p] * len(seen)
    cams.append(cams[0])  # point 0 observed twice in the same camera
    pts.append(0)
    order = np.argsort(cams, kind="stable")
    cam, pt = np.asarray(cams)[order], np.asarray(pts)[order]
    n = len(cam)
    return cam, pt, rng.normal(size=(n, 2, dc)), rng.normal(size=(n, 2, dg)), rng.normal(size=(2, 3, n)), rng.normal(size=(n, 2))


@pytest.mark.parametrize("dg, mapped", [(0, False), (4, False), (6, False), (4, True), (6, True)])
@pytest.mark.parametrize("linear_solver", ["dense", "sparse"])
def test_reduced_system_equals_the_dense_schur_complement(dg, mapped, linear_solver):
    """mapped: Fg_j = Fc_j·M_{c_j} (a GlobalMap), the global parts then from the camera blocks."""
    rng = np.random.default_rng(40 + dg)
    num_cameras, num_points, dc = 6, 14, 6
    cam, pt, fc, fg, e, r = _random_problem(rng, num_cameras, num_points, dc, dg)
    st = ReducedStructure(cam, pt, num_cameras, num_points, dc, dg, linear_solver)
    given = fg if dg else None
    if mapped:
        m = rng.normal(size=(num_cameras, dc, dg))
        fg = fc @ m[cam]
        given = GlobalMap(m[st.observed_cameras])
    # a prior block touching cameras 1, 3 and the globals (extra entries of S)
    prior_cols = np.concatenate([st.camera_columns(np.array([1, 3])).ravel(), st.global_columns])
    prior_jac = rng.normal(size=(3, len(prior_cols)))
    st.set_extra(np.repeat(prior_cols, len(prior_cols)), np.tile(prior_cols, len(prior_cols)))
    d_r, d_p = rng.uniform(0.1, 1.0, st.size), rng.uniform(0.1, 1.0, (3, num_points))

    ee = np.stack([np.bincount(pt, weights=e[0, a] * e[0, b] + e[1, a] * e[1, b], minlength=num_points) for a, b in _PAIRS3])
    grad_p = np.stack([np.bincount(pt, weights=e[0, i] * r[:, 0] + e[1, i] * r[:, 1], minlength=num_points) for i in range(3)])
    v = Cholesky3(ee[0] + d_p[0], ee[1], ee[2], ee[3] + d_p[1], ee[4], ee[5] + d_p[2])
    ztz, pairs, ztu = st.eliminate(v, e, fc, given, grad_p)
    s = st.assemble(st.normal(fc, given) - ztz, pairs, d_r, (prior_jac.T @ prior_jac).ravel())
    s = s if linear_solver == "dense" else s.toarray()
    grad_r = st.gradient(fc, given, r)

    j, size = dense_jacobian(cam, pt, fc, fg, e, num_cameras, num_points)
    normal = j.T @ j
    normal[np.ix_(prior_cols, prior_cols)] += prior_jac.T @ prior_jac
    normal[np.diag_indices(size)] += d_r
    normal[size:, size:] += np.diag(d_p.T.ravel())
    gradient = j.T @ r.ravel()
    n_rp, n_pp = normal[:size, size:], normal[size:, size:]
    schur = normal[:size, :size] - n_rp @ np.linalg.solve(n_pp, n_rp.T)
    rhs = -gradient[:size] + n_rp @ np.linalg.solve(n_pp, gradient[size:])
    scale = np.abs(schur).max()
    np.testing.assert_allclose(s, schur, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(grad_r, gradient[:size], rtol=0, atol=1e-12 * np.abs(gradient).max())
    np.testing.assert_allclose(ztu - grad_r, rhs, rtol=0, atol=1e-12 * np.abs(rhs).max())
    # the camera-global terms are non-trivial here (the test fails if they are dropped)
    if dg:
        assert np.abs(schur[: num_cameras * dc, num_cameras * dc :]).max() > 0.01 * scale
    # the solve (and, sparse, the bordered form: camera block + dense global columns) and F·y
    expected = np.linalg.solve(schur, rhs)
    for bordered in (False, True):
        matrix = st.assemble(st.normal(fc, given) - ztz, pairs, d_r, (prior_jac.T @ prior_jac).ravel(), bordered=bordered)
        if bordered and linear_solver == "sparse" and dg:
            assert isinstance(matrix, Bordered)
            np.testing.assert_allclose(matrix.toarray(), schur, rtol=0, atol=1e-12 * scale)
        y = st.solve(matrix, rhs)
        np.testing.assert_allclose(y, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(st.apply(fc, given, y).ravel(), j[:, :size] @ y, rtol=1e-12, atol=1e-12)


def test_reduced_system_with_no_pairs():
    """Points seen once (no pair products): S is the diagonal part minus each point's own term."""
    rng = np.random.default_rng(3)
    cam, pt = np.array([0, 0, 1, 2]), np.array([0, 1, 2, 3])
    fc, fg, e = rng.normal(size=(4, 2, 6)), rng.normal(size=(4, 2, 2)), rng.normal(size=(2, 3, 4))
    st = ReducedStructure(cam, pt, 3, 4, 6, 2, "dense")
    ee = np.stack([e[0, a] * e[0, b] + e[1, a] * e[1, b] for a, b in _PAIRS3]) + np.array([1.0, 0, 0, 1.0, 0, 1.0])[:, None]
    v = Cholesky3(*ee)
    ztz, pairs, _ = st.eliminate(v, e, fc, fg)
    assert pairs.shape == (0, 6, 6)
    s = st.assemble(st.normal(fc, fg) - ztz, pairs, np.zeros(st.size))
    j, size = dense_jacobian(cam, pt, fc, fg, e, 3, 4)
    normal = j.T @ j + np.diag(np.r_[np.zeros(size), np.ones(12)])
    schur = normal[:size, :size] - normal[:size, size:] @ np.linalg.solve(normal[size:, size:], normal[size:, :size])
    np.testing.assert_allclose(s, schur, rtol=0, atol=1e-12 * np.abs(schur).max())


def test_bordered_solve_refuses_an_indefinite_global_block():
    """S positive definite in the camera block but not as a whole: the bordered solve says so."""
    import scipy.sparse

    a = scipy.sparse.csc_matrix(np.diag([2.0, 3.0, 4.0]))
    border = np.array([[1.0], [1.0], [1.0], [0.5]])  # C − BᵀA⁻¹B = 0.5 − 13/12 < 0
    assert Bordered(a, border).solve(np.ones(4)) is None
    border[3, 0] = 2.0
    s = Bordered(a, border)
    np.testing.assert_allclose(s.solve(np.ones(4)), np.linalg.solve(s.toarray(), np.ones(4)), rtol=1e-12)


def test_the_rigs_global_jacobian_is_its_camera_jacobian_times_the_global_map():
    """PinholePoseModel(rig=True).global_from_camera: J_global = J_camera·M_c for every
    observation (the reduced system's GlobalMap relies on it); no map without the rig."""
    from dgeo_graph.estimate.bundle.models import PinholePoseModel

    rng = np.random.default_rng(11)
    model = PinholePoseModel(np.array([1000.0, 1010.0, 500.0, 400.0]), rig=True)
    cameras = np.hstack([rng.normal(0, 0.2, (5, 3)), rng.normal(0, 1, (5, 3))])
    points = rng.normal(0, 1, (40, 3)) + [0, 0, 12]
    globals_ = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 3)])
    ci, pi = rng.integers(0, 5, 90), rng.integers(0, 40, 90)
    _, _, jc, _, jg = model.linearize(cameras, points, globals_, ci, pi)
    m = model.global_from_camera(cameras, globals_)
    np.testing.assert_allclose(np.einsum("rkn,nka->ran", jc, m[ci]), jg, rtol=0, atol=1e-12 * np.abs(jg).max())
    assert PinholePoseModel(np.array([1000.0, 1010.0, 500.0, 400.0])).global_from_camera(cameras, np.zeros(0)) is None
