"""What scripts/bench_bundle.py relies on (no timing): generated BAL files read back exactly,
our final cost equals Ceres' (pycolmap) on generated BAL problems and on the plain aerial
bundle (same observations, same gauge), the plain block is the integrated problem's block,
and the solver's heap setting leaves results and later allocations alone."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from dgeo_graph.estimate.bundle import schur
from dgeo_graph.estimate.bundle.models import BalModel
from dgeo_graph.estimate.bundle.schur import SolverOptions, heap_reuse, solve_bundle
from dgeo_graph.io.bal import read_bal

pycolmap = pytest.importorskip("pycolmap")


def _bench():
    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_bundle.py"
    spec = importlib.util.spec_from_file_location("bench_bundle", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


bench = _bench()


@pytest.mark.parametrize("make", ["ring", "aerial"])
def test_generated_bal_file_round_trips_through_read_bal(tmp_path, make):
    rng = np.random.default_rng(5)
    if make == "ring":
        cameras, points, cam, pt, observed = bench.ring_scene_bal(rng, n_cameras=12, n_points=300)
    else:
        cameras, points, cam, pt, observed = bench.aerial_bal(rng, photos_per_strip=(5, 5), n_points=300)
    path = tmp_path / "generated.txt"
    bench.write_bal(path, cameras, points, cam, pt, observed)
    problem = read_bal(path)
    assert (problem.num_cameras, problem.num_points, problem.num_observations) == (len(cameras), len(points), len(cam))
    np.testing.assert_array_equal(problem.camera_parameters(), cameras)  # 17 digits: exact
    np.testing.assert_array_equal(problem.points, points)
    np.testing.assert_array_equal(problem.observed, observed)
    np.testing.assert_array_equal(problem.camera_index, cam)
    np.testing.assert_array_equal(problem.point_index, pt)
    assert np.bincount(pt).min() >= 2  # every point seen twice or more


def test_generated_bal_observations_follow_snavelys_model():
    """Noise-free, the generator's pixels are BalModel's at the true parameters (k1, k2 != 0)."""
    rng = np.random.default_rng(6)
    cameras, points, cam, pt, observed = bench.ring_scene_bal(rng, n_cameras=10, n_points=200, sigma_px=0.0)
    # the start is perturbed: re-solve to the truth is the solver's job; here check the model at the start
    # differs and the noise-free observations are reached by a tight solve (cost -> 0)
    result = solve_bundle(
        BalModel(),
        cameras,
        points,
        cam,
        pt,
        observed,
        options=SolverOptions(function_tolerance=1e-14, parameter_tolerance=1e-14, gradient_tolerance=1e-16, max_iterations=200),
    )
    assert result.initial_cost > 1.0 and result.final_cost < 1e-8 * result.initial_cost


@pytest.mark.parametrize("make", ["ring", "aerial"])
def test_our_final_cost_equals_pycolmaps_on_a_small_generated_bal_problem(tmp_path, make):
    rng = np.random.default_rng(7)
    if make == "ring":
        arrays = bench.ring_scene_bal(rng, n_cameras=12, n_points=400)
    else:
        arrays = bench.aerial_bal(rng, photos_per_strip=(6, 6), n_points=400)
    path = tmp_path / f"{make}.txt"
    bench.write_bal(path, *arrays)
    record = bench.bench_bal(path)
    assert record["initial_cost"] == pytest.approx(record["pycolmap_initial_cost"], rel=1e-9)
    assert record["ours_final_cost"] == pytest.approx(record["pycolmap_final_cost"], rel=1e-6)
    assert record["costs_equal"] and record["ours_final_cost"] < 0.1 * record["initial_cost"]
    assert record["dropped_observations"] == 0
    json.dumps(record)  # one JSON line


@pytest.fixture(scope="module")
def small_block():
    sim = bench.aerial_simulation(n_photos=40, n_observations=12_000, seed=11)
    problem = bench.aerial_problem(sim)
    return sim, problem, bench.plain_block(problem)


def test_plain_block_is_the_integrated_problems_block(small_block):
    sim, problem, block = small_block
    role = np.asarray(problem.point_role).astype(str)
    assert len(block.cameras) == len(problem.photo_ids) == len(sim.ins)
    assert block.num_observations == len(problem.obs_image) == len(sim.observations)  # nothing dropped
    assert len(block.control) == int(np.sum(role == "control")) and len(block.control_camera) == int(np.sum(role[problem.obs_point] == "control"))
    np.testing.assert_array_equal(np.sort(np.concatenate([block.pixels, block.control_pixels]), axis=0), np.sort(problem.pixels, axis=0))
    # the start poses are the INS chain's: projecting the true points lands within a few tens of pixels
    truth = dict(zip(sim.truth.point_ids.astype(str), sim.truth.points_object))
    model = bench.PinholePoseModel(block.intrinsics)
    pixels, depth = model.project(block.cameras, block.control, np.zeros(0), block.control_camera, block.control_index)
    assert np.all(depth > 0)
    assert np.max(np.abs(pixels.T - block.control_pixels)) < 200.0
    assert len(truth) >= len(block.points)


def test_plain_bundle_final_cost_equals_pycolmaps_with_control_fixed(small_block):
    _, _, block = small_block
    ours, _, _ = bench.solve_plain(block)
    rec, config = bench.plain_reconstruction(block)
    control_ids = sorted(config.constant_points)
    before = np.array([rec.points3D[i].xyz for i in control_ids])
    summary, _, _ = bench.ceres_solve(rec, config, "SPARSE_SCHUR", 1)
    assert len(control_ids) == len(block.control)
    np.testing.assert_array_equal(np.array([rec.points3D[i].xyz for i in control_ids]), before)  # the gauge held
    assert ours.num_observations_dropped == 0
    assert ours.initial_cost == pytest.approx(float(summary.initial_cost), rel=1e-9)
    assert ours.final_cost == pytest.approx(float(summary.final_cost), rel=1e-6)
    assert ours.final_cost < 0.5 * 0.5**2 * 2 * block.num_observations  # about sigma² per observation left
    # the same poses: projection centres within a millimetre
    from dgeo_graph.estimate.bundle import so3

    rotation = so3.matrix_from_vector(ours.cameras[:, :3])
    ours_centres = -np.einsum("nji,nj->ni", rotation, ours.cameras[:, 3:6])
    peer_centres = np.array([rec.image(i + 1).projection_center() for i in range(len(block.cameras))])
    np.testing.assert_allclose(ours_centres, peer_centres, rtol=0, atol=1e-3)


def test_aerial_record_has_the_issue_keys(small_block, monkeypatch):
    monkeypatch.setattr(bench, "aerial_simulation", lambda *a, **k: small_block[0])
    record = bench.bench_aerial(40, 12_000, 11, threads=(1,), integrated=True)
    for key in (
        "n_images",
        "n_observations",
        "ours_plain_s",
        "pycolmap_s",
        "ratio_plain",
        "ours_integrated_s",
        "integrated_overhead",
        "iterations_ours_plain",
        "iterations_pycolmap",
        "iterations_ours_integrated",
        "ours_plain_final_cost",
        "pycolmap_final_cost",
        "ours_integrated_final_cost",
    ):
        assert key in record, key
    assert record["plain_costs_equal"]
    # of times rounded to 1 ms: the ratio of the rounded times is within their rounding of it
    ratio = record["ours_integrated_s"] / record["ours_plain_s"]
    bound = 0.0005 * (1 + ratio) / (record["ours_plain_s"] - 0.0005) + 1e-4
    assert record["integrated_overhead"] == pytest.approx(ratio - 1, abs=bound)
    json.dumps(record)


def test_heap_reuse_leaves_results_and_later_allocations_alone():
    rng = np.random.default_rng(8)
    arrays = bench.ring_scene_bal(rng, n_cameras=8, n_points=150)
    first = solve_bundle(BalModel(), *arrays)
    with heap_reuse():
        with heap_reuse():  # nested: only the outermost sets and restores
            big = np.ones((8_000_000,))
        assert schur.heap_reuse_depth() == 1
        big += 1.0
        second = solve_bundle(BalModel(), *arrays)
    assert schur.heap_reuse_depth() == 0
    after = np.zeros((8_000_000,))
    assert float(big.sum()) == 16_000_000.0 and not after.any()
    assert second.final_cost == first.final_cost and second.iterations == first.iterations
    np.testing.assert_array_equal(second.cameras, first.cameras)


def test_factor_symmetric_solves_like_dense_and_refuses_singular():
    import scipy.sparse

    from dgeo_graph.estimate.bundle.reduced import factor_symmetric

    rng = np.random.default_rng(9)
    a = scipy.sparse.random(60, 60, density=0.05, random_state=1) + scipy.sparse.eye(60)
    s = (a @ a.T).tocsr()
    rhs = rng.normal(size=60)
    np.testing.assert_allclose(factor_symmetric(s).solve(rhs), np.linalg.solve(s.toarray(), rhs), rtol=1e-10, atol=1e-12)
    singular = s.tolil()
    singular[5, :] = 0.0
    singular[:, 5] = 0.0
    assert factor_symmetric(singular.tocsr()) is None


def test_the_bench_gives_both_solvers_the_same_first_radius(small_block):
    """``--radius``: ours and Ceres from the same first trust-region radius take the same steps
    to the same final cost, and from 1e8 fewer than from Ceres' 1e4 (the option reaches Ceres)."""
    from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle

    _, _, block = small_block
    model = bench.PinholePoseModel(block.intrinsics)
    prior = bench.FixedPointObservations(model, block.control_camera, block.control[block.control_index], block.control_pixels)
    steps = {}
    for radius in (1e4, 1e8):
        ours = solve_bundle(
            model,
            block.cameras,
            block.points,
            block.camera_index,
            block.point_index,
            block.pixels,
            priors=[prior],
            options=SolverOptions(initial_trust_region_radius=radius, **bench.TOLERANCES),
        )
        rec, config = bench.plain_reconstruction(block)
        summary, _, _ = bench.ceres_solve(rec, config, "SPARSE_SCHUR", 1, radius=radius)
        assert ours.iterations == bench.steps(summary)
        assert ours.final_cost == pytest.approx(float(summary.final_cost), rel=1e-9)
        steps[radius] = ours.iterations
    assert steps[1e8] < steps[1e4]


def test_the_integrated_bundle_holds_its_per_observation_arrays_once():
    """The integrated bundle's traced peak (numpy's buffers, tracemalloc) on a 250-photo block
    (76 541 observations, the sparse statistics' path) stays under 1 900 bytes per observation.
    Measured 1 687 with each per-observation array held once; 2 099 before, when the pseudo rows
    were (N, 2, 3) of mostly zeros, the model copied its L, the start values kept theirs and the
    elimination's work arrays lived on through the statistics."""
    import tracemalloc

    from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle

    problem = bench.aerial_problem(bench.aerial_simulation(n_photos=250, n_observations=75_000, seed=1600))
    n = len(problem.obs_image)
    tracemalloc.start()
    try:
        adjusted = adjust_bundle(problem, BundleOptions(threads=1, precision=True, points_precision=True))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert adjusted.converged and adjusted.normalised_residuals is not None and adjusted.precision is not None
    assert peak / n < 1900, f"{peak / n:.0f} bytes per observation"
