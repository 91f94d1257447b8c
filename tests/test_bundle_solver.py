"""The vectorised Schur bundle solver: BAL reader, model Jacobians, GTSAM and Ceres (pycolmap)
agreement on Ladybug-49, synthetic pinhole blocks with and without a shared boresight/lever arm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import check_jacobians, strip_block, synthetic_block

from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.models import BalModel, GlobalPrior, PinholePoseModel, PosePrior
from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle
from dgeo_graph.io.bal import BalFormatError, read_bal

LADYBUG = Path(__file__).parent / "data" / "bal" / "problem-49-7776-pre.txt"


@pytest.fixture(scope="module")
def ladybug():
    return read_bal(LADYBUG)


def _cost_and_depth(model, cameras, points, globals_, camera_index, point_index, observed):
    pixels, depth = model.project(cameras, points, globals_, camera_index, point_index)
    r = pixels - observed.T
    return 0.5 * np.sum(r * r, axis=0), depth


# ---- reader ----------------------------------------------------------------------------------


def test_reader_counts_and_arrays(ladybug):
    assert (ladybug.num_cameras, ladybug.num_points, ladybug.num_observations) == (49, 7776, 31843)
    assert ladybug.camera_index.dtype == np.int32 and ladybug.point_index.dtype == np.int32
    assert ladybug.observed.shape == (31843, 2) and ladybug.points.shape == (7776, 3)
    assert ladybug.intrinsics.shape == (49, 3) and ladybug.rotation_vectors.shape == (49, 3)
    assert ladybug.observed[0].tolist() == [-332.65, 262.09]
    assert ladybug.intrinsics[0, 0] == pytest.approx(399.751526)
    assert not ladybug.points.flags.writeable


def test_initial_cost_matches_published_figure(ladybug):
    """Published ½Σr² = 8.5091e+05 counts all observations, the 31 behind a camera included."""
    per_obs, depth = _cost_and_depth(BalModel(), ladybug.camera_parameters(), ladybug.points, None, ladybug.camera_index, ladybug.point_index, ladybug.observed)
    assert float(f"{per_obs.sum():.4e}") == 8.5091e5
    assert int(np.sum(depth <= 0)) == 31
    assert per_obs[depth > 0].sum() == pytest.approx(850802.0903411808, rel=1e-12)


def _write(tmp_path, text):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    return path


GOOD = "2 1 2\n0 0 1.0 2.0\n1 0 3.0 4.0\n" + "0.1\n" * 18 + "1\n2\n3\n"


@pytest.mark.parametrize(
    "text, line, words",
    [
        (GOOD.rsplit("\n", 3)[0] + "\n", 22, "file ends after 30 numbers"),  # truncated in the points
        ("2 1 2\n0 0 1.0 2.0\n", 2, "truncated in the observations"),
        (GOOD.replace("3.0 4.0", "3.0 x4"), 3, "expected a number, found 'x4'"),
        (GOOD.replace("1 0 3.0", "2 0 3.0"), 3, "observation 1: camera index 2 is not an integer in [0, 2)"),
        (GOOD.replace("1 0 3.0", "1 5 3.0"), 3, "point index 5 is not"),
        (GOOD.replace("1 0 3.0", "1 0.5 3.0"), 3, "point index 0.5"),
        (GOOD + "7\n", 25, "expected end of file"),
        ("2 1\n", 1, "expected a header"),
        ("2 -1 2\n" + GOOD.split("\n", 1)[1], 1, "non-negative integer counts"),
        (GOOD.replace("0 0 1.0 2.0", "0 0 nan 2.0"), 2, "expected a finite number, found nan"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, text, line, words):
    path = _write(tmp_path, text)
    with pytest.raises(BalFormatError) as caught:
        read_bal(path)
    message = str(caught.value)
    assert "\n" not in message and words in message
    assert caught.value.line == line and message.startswith(f"{path}:{line}: ")
    assert isinstance(caught.value, ValueError) and caught.value.path == str(path)


def test_good_small_file_reads(tmp_path):
    problem = read_bal(_write(tmp_path, GOOD))
    assert problem.camera_index.tolist() == [0, 1] and problem.points.tolist() == [[1.0, 2.0, 3.0]]


# ---- Jacobians --------------------------------------------------------------------------------


def test_bal_jacobians_match_central_differences(ladybug):
    rng = np.random.default_rng(1)
    sel = rng.choice(ladybug.num_observations, 400, replace=False)
    cameras = ladybug.camera_parameters()
    cameras[:, 6] *= 1.0 + 0.01 * rng.standard_normal(len(cameras))
    cameras[:, 7:9] = rng.normal(0, [0.05, 0.01], size=(len(cameras), 2))  # exercise the k1, k2 terms
    check_jacobians(BalModel(), cameras, np.array(ladybug.points), None, ladybug.camera_index[sel], ladybug.point_index[sel])


@pytest.mark.parametrize("rig", [False, True])
def test_pinhole_jacobians_match_central_differences(rig):
    block = synthetic_block(np.random.default_rng(2), num_cameras=5, num_points=60)
    model = PinholePoseModel(block["intrinsics"], rig=rig)
    globals_ = np.array([0.02, -0.01, 0.03, 0.1, -0.05, 0.2]) if rig else None
    check_jacobians(model, block["cameras"], block["points"], globals_, block["camera_index"], block["point_index"])


def test_prior_jacobians_match_central_differences():
    rng = np.random.default_rng(3)
    cameras = np.hstack([rng.normal(0, 0.5, (4, 3)), rng.normal(0, 2, (4, 3))])
    prior = PosePrior([0, 2, 3], cameras[[0, 2, 3]] + rng.normal(0, 0.05, (3, 6)), np.diag(rng.uniform(1, 5, 6)))
    _, _, jac, _ = prior.linearize(cameras, None)
    model = PinholePoseModel([500.0, 500.0, 0.0, 0.0])
    for k in range(6):
        delta = np.zeros((4, 6))
        delta[:, k] = 1e-6
        numeric = (prior.residuals(model.retract_cameras(cameras, delta), None) - prior.residuals(model.retract_cameras(cameras, -delta), None)) / 2e-6
        assert np.allclose(numeric, jac[:, :, k], rtol=1e-6, atol=1e-8)
    g = np.array([0.3, -0.2, 0.1, 1.0, 2.0, 3.0])
    gprior = GlobalPrior(g + 0.05, np.eye(6) * 3.0)
    rig = PinholePoseModel([500.0, 500.0, 0.0, 0.0], rig=True)
    _, _, _, jg = gprior.linearize(None, g)
    for k in range(6):
        delta = np.zeros(6)
        delta[k] = 1e-6
        numeric = (gprior.residuals(None, rig.retract_globals(g, delta)) - gprior.residuals(None, rig.retract_globals(g, -delta))) / 2e-6
        assert np.allclose(numeric[0], jg[0, :, k], rtol=1e-6, atol=1e-8)


def test_rotation_round_trips():
    rng = np.random.default_rng(4)
    axis = rng.normal(0, 1.0, (200, 3))
    w = axis / np.linalg.norm(axis, axis=1, keepdims=True) * rng.uniform(0, 3.1, (200, 1))  # angles < π
    w[:5] *= 1e-10
    assert np.allclose(so3.vector_from_matrix(so3.matrix_from_vector(w)), w, atol=1e-12)
    assert np.allclose(so3.vector_from_quaternion(so3.quaternion_from_vector(w)), w, atol=1e-12)


# ---- peers on Ladybug ---------------------------------------------------------------------------


def test_cost_equals_gtsam_graph_error(ladybug):
    from dgeo_graph.estimate.bundle.peers import gtsam_bal_error

    rng = np.random.default_rng(5)
    cameras = ladybug.camera_parameters()
    cameras[:, :6] += rng.normal(0, 1e-3, (len(cameras), 6))
    points = ladybug.points + rng.normal(0, 1e-3, ladybug.points.shape)
    per_obs, depth = _cost_and_depth(BalModel(), cameras, points, None, ladybug.camera_index, ladybug.point_index, ladybug.observed)
    front = depth > 0
    ours = per_obs[front].sum()
    assert gtsam_bal_error(ladybug, cameras, points, observations=front) == pytest.approx(ours, rel=1e-12)


def test_our_gtsam_conversion_agrees_with_gtsam_read_bal(ladybug):
    """gtsam.readBal converts BAL's −z camera itself; its graph's error equals our cost over
    the observations in front (gtsam 4.3.0's GeneralSFMFactor gives the 31 behind zero error)."""
    import gtsam

    from dgeo_graph.estimate.bundle.peers import gtsam_bal_error

    sfm = gtsam.readBal(str(LADYBUG))
    theirs = sfm.generalSfmFactors().error(gtsam.initialCamerasAndPointsEstimate(sfm))
    per_obs, depth = _cost_and_depth(BalModel(), ladybug.camera_parameters(), ladybug.points, None, ladybug.camera_index, ladybug.point_index, ladybug.observed)
    assert theirs == pytest.approx(per_obs[depth > 0].sum(), rel=1e-12)
    assert gtsam_bal_error(ladybug) == pytest.approx(theirs, rel=1e-12)


def test_ladybug_reaches_the_ceres_final_cost(ladybug):
    """Same observation set as pycolmap (its cost functor zeroes the 31 behind a camera; we
    drop them at the start), same final cost; published Ceres figure 1.330848e+04."""
    from dgeo_graph.estimate.bundle.peers import gtsam_bal_error, run_pycolmap

    result = solve_bundle(BalModel(), ladybug.camera_parameters(), ladybug.points, ladybug.camera_index, ladybug.point_index, ladybug.observed)
    peer = run_pycolmap(ladybug)
    assert result.num_observations_dropped == 31 and result.num_observations_used == 31843 - 31
    assert peer.initial_cost == pytest.approx(result.initial_cost, rel=1e-12)
    assert result.final_cost == pytest.approx(peer.final_cost, rel=1e-6)
    assert float(f"{result.final_cost:.6e}") == 1.330848e4
    assert result.termination == "function_tolerance"
    assert np.all(np.diff(result.cost_history) < 0)
    # the accepted parameters, re-evaluated by GTSAM; pycolmap's, re-evaluated by us
    gtsam_final = gtsam_bal_error(ladybug, result.cameras, result.points, result.used)
    assert gtsam_final == pytest.approx(result.final_cost, rel=1e-12)
    per_obs, _ = _cost_and_depth(BalModel(), peer.cameras, peer.points, None, ladybug.camera_index, ladybug.point_index, ladybug.observed)
    assert per_obs[result.used].sum() == pytest.approx(peer.final_cost, rel=1e-9)
    assert set(result.timings) >= {"jacobians", "schur", "solve", "back_substitution"}


# ---- synthetic pinhole blocks ---------------------------------------------------------------


def _perturbed(rng, cameras, points):
    return (cameras + np.hstack([rng.normal(0, 0.01, (len(cameras), 3)), rng.normal(0, 0.05, (len(cameras), 3))]), points + rng.normal(0, 0.05, points.shape))


def _perturbed_about_centres(rng, cameras, points):
    """Rotations by ~0.01 rad about the camera centres, centres and points by ~5 cm (far from
    the origin, perturbing t = −R·c directly would move the centre by |c|·0.01)."""
    rotation = so3.matrix_from_vector(cameras[:, :3])
    centres = -np.einsum("nji,nj->ni", rotation, cameras[:, 3:6]) + rng.normal(0, 0.05, (len(cameras), 3))
    w = so3.compose_left(rng.normal(0, 0.01, (len(cameras), 3)), cameras[:, :3])
    t = -np.einsum("nij,nj->ni", so3.matrix_from_vector(w), centres)
    return np.hstack([w, t]), points + rng.normal(0, 0.05, points.shape)


def _gauge_priors(cameras, sigma=1e-6):
    """Two cameras held at their true poses (a 7-DoF gauge needs at least that)."""
    return [PosePrior([0, len(cameras) - 1], cameras[[0, -1]], np.eye(6) / sigma)]


TIGHT = SolverOptions(function_tolerance=1e-15, gradient_tolerance=1e-12, parameter_tolerance=1e-15, max_iterations=60)


@pytest.mark.parametrize("linear_solver", ["dense", "sparse"])
def test_noise_free_block_recovers_truth(linear_solver):
    rng = np.random.default_rng(7)
    block = synthetic_block(rng)
    cameras0, points0 = _perturbed(rng, block["cameras"], block["points"])
    options = SolverOptions(**{**TIGHT.__dict__, "linear_solver": linear_solver})
    result = solve_bundle(
        PinholePoseModel(block["intrinsics"]),
        cameras0,
        points0,
        block["camera_index"],
        block["point_index"],
        block["observed"],
        priors=_gauge_priors(block["cameras"]),
        options=options,
    )
    assert result.final_cost < 1e-12
    assert np.max(np.abs(result.cameras - block["cameras"])) < 1e-8
    assert np.max(np.abs(result.points - block["points"])) < 1e-8


@pytest.mark.parametrize("linear_solver", ["dense", "sparse"])
def test_noise_free_rig_recovers_boresight_and_lever_arm(linear_solver):
    """Body poses with priors at their true values, boresight and lever arm free (global block)."""
    rng = np.random.default_rng(8)
    block = synthetic_block(rng, num_cameras=8, num_points=300)
    boresight, lever = np.array([0.01, -0.02, 0.015]), np.array([0.1, -0.2, 0.3])
    r_b = so3.matrix_from_vector(boresight)
    # cam_from_world = cam_from_body ∘ body_from_world  =>  body_from_world = body_from_cam ∘ cam_from_world
    r_c = so3.matrix_from_vector(block["cameras"][:, :3])
    r_body = np.einsum("ij,njk->nik", r_b.T, r_c)
    t_body = np.einsum("ij,nj->ni", r_b.T, block["cameras"][:, 3:6]) + lever
    body = np.hstack([so3.vector_from_matrix(r_body), t_body])
    model = PinholePoseModel(block["intrinsics"], rig=True)
    pixels, _ = model.project(body, block["points"], np.concatenate([boresight, lever]), block["camera_index"], block["point_index"])
    assert np.allclose(pixels.T, block["observed"], atol=1e-9)
    priors = [PosePrior(np.arange(len(body)), body, np.eye(6) * 1e3)]
    _, points0 = _perturbed(rng, block["cameras"], block["points"])
    result = solve_bundle(
        model,
        body,
        points0,
        block["camera_index"],
        block["point_index"],
        block["observed"],
        globals_=np.zeros(6),
        priors=priors,
        options=SolverOptions(**{**TIGHT.__dict__, "linear_solver": linear_solver}),
    )
    assert np.max(np.abs(result.globals_ - np.concatenate([boresight, lever]))) < 1e-8
    assert np.max(np.abs(result.points - block["points"])) < 1e-8


def test_noisy_block_rms_matches_sigma():
    """σ = 0.5 px: RMS of the 2N pixel residuals within ±10 % of σ·sqrt(redundancy / 2N),
    redundancy = 2N − (6C + 3P − 12) (two camera poses held by strong priors)."""
    rng = np.random.default_rng(9)
    block = synthetic_block(rng, num_cameras=12, num_points=800)
    sigma = 0.5
    observed = block["observed"] + rng.normal(0, sigma, block["observed"].shape)
    cameras0, points0 = _perturbed(rng, block["cameras"], block["points"])
    model = PinholePoseModel(block["intrinsics"])
    result = solve_bundle(model, cameras0, points0, block["camera_index"], block["point_index"], observed, priors=_gauge_priors(block["cameras"]))
    per_obs, _ = _cost_and_depth(model, result.cameras, result.points, None, block["camera_index"], block["point_index"], observed)
    n = 2 * len(observed)
    redundancy = n - (6 * len(block["cameras"]) + 3 * len(block["points"]) - 12)
    rms = np.sqrt(2 * per_obs.sum() / n)
    expected = sigma * np.sqrt(redundancy / n)
    assert 0.9 * expected < rms < 1.1 * expected
    assert result.termination in ("function_tolerance", "gradient_tolerance", "parameter_tolerance")


def test_bad_inputs_are_one_line_errors():
    block = synthetic_block(np.random.default_rng(10), num_cameras=3, num_points=40)
    model = PinholePoseModel(block["intrinsics"])
    args = (block["cameras"], block["points"], block["camera_index"], block["point_index"], block["observed"])
    with pytest.raises(ValueError, match="out of range"):
        solve_bundle(model, args[0][:2], *args[1:])
    with pytest.raises(ValueError, match="global parameters"):
        solve_bundle(model, *args, globals_=np.zeros(6))
    behind = args[0].copy()
    behind[:, 3:6] = -behind[:, 3:6] - [0, 0, 100]  # every point behind every camera
    with pytest.raises(ValueError, match="in front of its camera"):
        solve_bundle(model, behind, *args[1:])


def test_sparse_and_dense_paths_take_the_same_steps():
    """150-camera strip (900 reduced variables): SuperLU and dense Cholesky, same iterates."""
    rng = np.random.default_rng(12)
    cameras, points, intrinsics, ci, pi, observed = strip_block(rng, 150)
    cameras0, points0 = _perturbed_about_centres(rng, cameras, points)
    priors = _gauge_priors(cameras, sigma=1e-3)
    dense, sparse = (
        solve_bundle(PinholePoseModel(intrinsics), cameras0, points0, ci, pi, observed, priors=priors, options=SolverOptions(linear_solver=solver))
        for solver in ("dense", "sparse")
    )
    assert dense.iterations == sparse.iterations and dense.termination == sparse.termination
    assert sparse.final_cost == pytest.approx(dense.final_cost, rel=1e-10)
    assert np.allclose(sparse.cost_history, dense.cost_history, rtol=1e-9)


@pytest.mark.long
def test_two_thousand_camera_strip_on_the_sparse_path():
    """2 000 cameras, ~87 000 observations (12 000 reduced variables): auto picks SuperLU and
    the RMS lands in the σ band (16–21 s here; the 6 km chain takes all 100 iterations)."""
    rng = np.random.default_rng(12)
    cameras, points, intrinsics, ci, pi, observed = strip_block(rng, 2000)
    cameras0, points0 = _perturbed_about_centres(rng, cameras, points)
    result = solve_bundle(PinholePoseModel(intrinsics), cameras0, points0, ci, pi, observed, priors=_gauge_priors(cameras, sigma=1e-3))
    n = 2 * len(observed)
    redundancy = n - (6 * len(cameras) + 3 * len(points) - 12)
    rms = np.sqrt(2 * result.final_cost / n)
    assert 0.9 < rms / (0.5 * np.sqrt(redundancy / n)) < 1.1


@pytest.mark.parametrize("start_error", [0.0, 0.06])
def test_the_integrated_bundles_first_radius_reaches_ceres_radius_minimum(start_error):
    """The integrated bundle's first trust-region radius (1e8, almost Gauss–Newton) and Ceres'
    1e4 reach the same minimum: the noisy aerial block from its georeferenced start (fewer
    iterations), and from a boresight start 0.06 rad (3.4°) off, where the first steps are
    rejected and the radius shrinks as in Ceres."""
    from helpers import problem_from_sim

    from dgeo_graph.datasets.aerial import simulate_aerial
    from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle

    assert BundleOptions().initial_trust_region_radius == 1e8
    sim = simulate_aerial(np.random.default_rng(4), check_points=False)
    problem = problem_from_sim(sim, misalignment=(start_error, -start_error, start_error))
    wide, ceres = (adjust_bundle(problem, BundleOptions(initial_trust_region_radius=r)) for r in (1e8, 1e4))
    assert wide.converged and ceres.converged
    assert wide.s0 == pytest.approx(ceres.s0, rel=1e-9)
    sigma_e, sigma_l = np.sqrt(np.diag(ceres.misalignment_cov)), np.sqrt(np.diag(ceres.lever_arm_cov))
    assert np.all(np.abs(wide.misalignment - ceres.misalignment) < 1e-4 * sigma_e)
    assert np.all(np.abs(wide.lever_arm - ceres.lever_arm) < 1e-4 * sigma_l)
    np.testing.assert_allclose(wide.redundancy_numbers, ceres.redundancy_numbers, rtol=0, atol=1e-8)
    if not start_error:
        assert wide.iterations_total < ceres.iterations_total
    # each result records the LM settings it ran with (BUNDLE.json's optimizer)
    assert wide.solver["initial_trust_region_radius"] == 1e8 and ceres.solver["initial_trust_region_radius"] == 1e4
    assert {k: wide.solver[k] for k in ("function_tolerance", "parameter_tolerance", "gradient_tolerance")} == dict(
        function_tolerance=1e-12, parameter_tolerance=1e-12, gradient_tolerance=1e-14
    )


def test_bundle_json_records_the_lm_settings(tmp_path):
    """BUNDLE.json's optimizer: the first trust-region radius, the tolerances and the
    iteration limit the LM ran with, beside its termination (a run can be repeated)."""
    import json
    import os

    from dgeo_graph.cli.command import main

    project = os.path.join(os.path.dirname(__file__), os.pardir, "datasets", "lab_bundle", "project.toml")
    assert main(["bundle", project, "-o", str(tmp_path / "B.json")]) == 0
    optimizer = json.loads((tmp_path / "B.json").read_text())["optimizer"]
    assert optimizer["message"] == "function_tolerance"
    assert {
        k: optimizer[k] for k in ("initial_trust_region_radius", "function_tolerance", "parameter_tolerance", "gradient_tolerance", "max_iterations")
    } == dict(initial_trust_region_radius=1e8, function_tolerance=1e-12, parameter_tolerance=1e-12, gradient_tolerance=1e-14, max_iterations=100)


@pytest.mark.parametrize("radius", [0.0, -1.0, float("nan"), float("inf")])
def test_a_first_radius_that_is_no_positive_number_is_refused(radius):
    """BundleOptions.initial_trust_region_radius ≤ 0, nan or inf: a one-line DataError naming
    the key, before any work."""
    from helpers import problem_from_sim

    from dgeo_graph.datasets.lab_images import simulate_lab_images
    from dgeo_graph.errors import DataError
    from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle

    problem = problem_from_sim(simulate_lab_images(np.random.default_rng(2)))
    with pytest.raises(DataError, match="initial trust-region radius must be a positive number") as caught:
        adjust_bundle(problem, BundleOptions(initial_trust_region_radius=radius))
    assert "\n" not in str(caught.value) and caught.value.key == "initial_trust_region_radius"
