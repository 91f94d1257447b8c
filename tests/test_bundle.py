"""The integrated bundle (dgeo_graph.estimate.bundle.integrated; contract: tools/bundle_contract.md):
noise-free recovery, GTSAM's cost and marginals, redundancy numbers, bands with noise, Monte-Carlo
honesty of the reported sigmas, the angle-level calibration of the bundle's own EO, bad inputs."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from dgeo_graph.datasets.aerial import simulate_aerial
from dgeo_graph.datasets.lab_images import simulate_lab_images

from dgeo_graph import conventions
from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate import statistics
from dgeo_graph.estimate.bundle import integrated
from dgeo_graph.estimate.bundle.covariance import NormalSystem
from dgeo_graph.estimate.bundle.gtsam_graph import OFFSET_KEY, gtsam_graph, offset_tangent_map
from dgeo_graph.estimate.bundle.integrated import BundleOptions, BundleProblem, adjust_bundle
from dgeo_graph.estimate.bundle.start import start_values
from dgeo_graph.georef.camera import Camera

INS_SIGMA = tuple(np.radians([0.005, 0.005, 0.025]))
NOISE_FREE = dict(image_sigma_px=0.0, ins_sigma=(0.0, 0.0, 0.0), position_sigma=(0.0, 0.0, 0.0))


def problem_from_sim(sim, estimate=("misalignment", "lever-arm"), misalignment=(0, 0, 0), lever_arm=(0, 0, 0), gnss=True,
                     ins_sigma=None, position_sigma=None, pixel_sigma=None, control_sigma=None, **kw) -> BundleProblem:
    """A BundleProblem of a simulation; the stated sigmas default to the simulated ones (give
    them for noise-free data)."""
    frame, ins = sim.object_frame, sim.ins
    n = len(ins)
    s_ins = np.asarray(ins.sigma) if ins_sigma is None else np.broadcast_to(ins_sigma, (n, 3))
    s_pos = sim.position_sigma if position_sigma is None else np.broadcast_to(position_sigma, (n, 3))
    photo_ids = tuple(ins.ids)
    where = {p: k for k, p in enumerate(photo_ids)}
    obs = sim.observations
    ids = list(dict.fromkeys([str(p) for p in sim.points.ids] + [str(p) for p in obs.point_ids]))
    qidx = {p: k for k, p in enumerate(ids)}
    role = np.array(["tie"] * len(ids), dtype=object)
    xyz = np.full((len(ids), 3), np.nan)
    cov = np.zeros((len(ids), 3, 3))
    for k, p in enumerate(sim.points.ids):
        q = qidx[str(p)]
        role[q], xyz[q] = sim.points.role[k], sim.points.object[k]
        cov[q] = np.diag((sim.points.sigma[k] if control_sigma is None else np.asarray(control_sigma, float)) ** 2)
    return BundleProblem(
        photo_ids=photo_ids, convention=conventions.get(sim.system), mounting_deg=sim.mounting_deg, camera=sim.camera,
        frame=frame, reference_object=frame.object_coordinates(ins.lat, ins.lon, ins.height), roll=np.asarray(ins.roll),
        pitch=np.asarray(ins.pitch), heading=np.asarray(ins.heading), object_from_nav=frame.object_from_nav(ins.lat, ins.lon),
        ins_angle_cov=np.einsum("ni,ij->nij", s_ins ** 2, np.eye(3)),
        position_cov=np.einsum("ni,ij->nij", s_pos ** 2, np.eye(3)) if gnss else None,
        obs_image=np.array([where[str(i)] for i in obs.image_ids]), obs_point=np.array([qidx[str(p)] for p in obs.point_ids]),
        pixels=np.asarray(obs.pixels, float),
        pixel_sigma=np.asarray(obs.sigma, float) if pixel_sigma is None else np.full((len(obs), 2), float(pixel_sigma)),
        point_ids=tuple(ids), point_role=role, point_object=xyz, point_cov=cov, misalignment=np.asarray(misalignment, float),
        lever_arm=np.asarray(lever_arm, float), estimate=frozenset(estimate), **kw)


def _stated_lab(**kw):
    return dict(ins_sigma=INS_SIGMA, position_sigma=0.002, pixel_sigma=0.22, **kw)


def _assert_recovered(res, sim, rad=1e-8, m=1e-6):
    t = sim.truth
    np.testing.assert_allclose(res.misalignment, t.misalignment, rtol=0, atol=rad)
    np.testing.assert_allclose(res.lever_arm, t.lever_arm_body, rtol=0, atol=m)
    np.testing.assert_allclose(res.projection_centres, t.centres, rtol=0, atol=m)
    np.testing.assert_allclose(res.image_from_object, t.image_from_object, rtol=0, atol=rad)
    np.testing.assert_allclose(res.reference_object, t.reference_object, rtol=0, atol=m)


@pytest.mark.parametrize("system,mounting", [("bluh", 0), ("patb", 0), ("bluh", 90), ("patb", 270)])
def test_noise_free_lab_recovers_calibration_and_poses(system, mounting):
    sim = simulate_lab_images(np.random.default_rng(3), system=system, mounting_deg=mounting,
                              control_sigma=(0.0, 0.0, 0.0), **NOISE_FREE)
    res = adjust_bundle(problem_from_sim(sim, **_stated_lab()))
    assert res.converged, res.termination
    _assert_recovered(res, sim)
    assert res.s0 < 1e-6 and res.redundancy > 0 and res.dropped_single_ray == () and res.blunders == ()


@pytest.mark.parametrize("system", ["bluh", "patb"])
def test_noise_free_aerial_recovers_calibration_and_poses(system):
    sim = simulate_aerial(np.random.default_rng(4), system=system, photos_per_strip=(6, 6), n_points=150, n_control=6,
                          check_points=False, control_sigma=(0.0, 0.0, 0.0), **NOISE_FREE)
    res = adjust_bundle(problem_from_sim(sim, ins_sigma=INS_SIGMA, position_sigma=0.3, pixel_sigma=0.5))
    assert res.converged, res.termination
    _assert_recovered(res, sim)
    mask = np.array([r == "tie" for r in res.point_role])
    truth = dict(zip(sim.truth.point_ids, sim.truth.points_object))
    xyz = np.array([truth[p] for p, r in zip(res.point_ids, res.point_role) if r == "tie"])
    np.testing.assert_allclose(res.points[mask], xyz, rtol=0, atol=1e-6)


def test_noise_free_radial_distortion_and_weighted_control():
    cam = Camera(width=3060, height=2036, focal=28.0 / 0.009, model="radial", k1=-0.08, k2=0.02)
    sim = simulate_lab_images(np.random.default_rng(5), camera=cam, control_sigma=(0.0, 0.0, 0.0), **NOISE_FREE)
    res = adjust_bundle(problem_from_sim(sim, **_stated_lab(control_sigma=(5e-4, 5e-4, 5e-4))))
    _assert_recovered(res, sim)


@pytest.mark.parametrize("estimate", [("misalignment",), ("lever-arm",), ()])
def test_fixed_calibration_blocks_are_not_variables(estimate):
    sim = simulate_lab_images(np.random.default_rng(6), control_sigma=(0.0, 0.0, 0.0), **NOISE_FREE)
    t = sim.truth
    prob = problem_from_sim(sim, estimate=estimate, misalignment=t.misalignment, lever_arm=t.lever_arm_body, **_stated_lab())
    graph = integrated._Graph(prob, start_values(prob))
    assert graph.model.global_dim == 3 * len(estimate)
    res = adjust_bundle(prob)
    _assert_recovered(res, sim)
    fixed_e, fixed_l = "misalignment" not in estimate, "lever-arm" not in estimate
    assert np.all(res.misalignment_cov == 0) == fixed_e and np.all(res.lever_arm_cov == 0) == fixed_l
    if fixed_e:
        np.testing.assert_array_equal(res.misalignment, prob.misalignment)
    if fixed_l:
        np.testing.assert_array_equal(res.lever_arm, prob.lever_arm)


def _solved_lab(seed=1, **kw):
    sim = simulate_lab_images(np.random.default_rng(seed), **kw)
    prob = problem_from_sim(sim)
    graph = integrated._Graph(prob, start_values(prob))
    cams, pts, glob, info = integrated._solve(graph, prob, BundleOptions())
    return sim, prob, graph, (cams, pts, glob), info


def test_cost_and_marginals_equal_gtsam_on_the_lab_block():
    """GTSAM's own factors (ProjectionFactorPPPCal3_S2, PoseRotationPrior3D, GPSFactor,
    PriorFactorPoint3) at the same values: graph.error = our cost (1e-9), Marginals of the camera
    offset = our Q of [b, l] (1e-6)."""
    sim, prob, graph, (cams, pts, glob), info = _solved_lab()
    sv = graph.sv
    for values in ((sv.cameras, sv.points, sv.globals_full[sv.free]), (cams, pts, glob)):
        normal = NormalSystem(graph.model, graph.observed().T, *values, graph.priors)
        g, v = gtsam_graph(graph, prob, *values)
        ours = 0.5 * float(np.sum(normal.residuals ** 2))
        assert g.error(v) == pytest.approx(ours, rel=1e-9)
    assert ours == pytest.approx(info["cost"], rel=1e-12)
    normal.check_points(list(prob.point_ids))
    normal.check_determinacy(str)
    a = offset_tangent_map(graph.model.full_globals(glob))
    theirs = a @ gtsam.Marginals(g, v).marginalCovariance(OFFSET_KEY) @ a.T
    np.testing.assert_allclose(normal.global_covariance(), theirs, rtol=0, atol=1e-6 * np.abs(theirs).max())
    np.testing.assert_allclose(np.diag(normal.global_covariance()), np.diag(theirs), rtol=1e-6)


def test_redundancy_numbers_equal_the_dense_hat_matrix():
    """Q_vv·P from the Schur structure = I − J (JᵀJ)⁻¹ Jᵀ of the whole (dense) system, and all
    redundancy numbers (images + priors) sum to the redundancy."""
    sim, prob, graph, (cams, pts, glob), info = _solved_lab(seed=2)
    normal = NormalSystem(graph.model, graph.observed().T, cams, pts, glob, graph.priors)
    normal.check_points(list(prob.point_ids))
    normal.check_determinacy(str)
    rows = np.flatnonzero(~graph.is_pseudo)
    h = normal.hat_blocks(rows, np.zeros(0, dtype=np.int64))
    j = np.hstack([normal.j_r.toarray(), normal.j_p.toarray()])
    hat = j @ np.linalg.solve(j.T @ j, j.T)
    dense = np.stack([hat[np.ix_([2 * k, 2 * k + 1], [2 * k, 2 * k + 1])] for k in rows])
    np.testing.assert_allclose(h, dense, rtol=0, atol=1e-9)
    res = adjust_bundle(prob)
    padding = np.count_nonzero(~j.any(axis=1))  # the zero second row of each control point's z pseudo-observation
    assert np.trace(np.eye(len(hat)) - hat) - padding == pytest.approx(res.redundancy, abs=1e-6)
    assert res.normalised_residuals.shape == (res.n_observations, 2)
