"""The BAL problem in two peer libraries: GTSAM (cost check) and pycolmap/Ceres (reference).

Both use cameras looking down +z, BAL looks down −z. With F = diag(1, −1, −1) the peer's
camera frame is P' = F·P = (F·R)·X + F·t, so the peer's normalised point is (p.x, −p.y) and
its pixel is (u, −v) for BAL's (u, v): observations are given to the peers with v negated,
which leaves every residual's norm, hence the cost ½Σr², unchanged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import so3
from .problems import BalProblem

__all__ = ["gtsam_bal_graph", "gtsam_bal_error", "colmap_reconstruction", "run_pycolmap", "PycolmapRun"]

_FLIP = np.diag([1.0, -1.0, -1.0])


def _parameters(problem: BalProblem, cameras, points):
    cameras = problem.camera_parameters() if cameras is None else np.asarray(cameras, dtype=np.float64)
    points = problem.points if points is None else np.asarray(points, dtype=np.float64)
    return cameras, points


def _selection(problem: BalProblem, observations) -> np.ndarray:
    n = problem.num_observations
    if observations is None:
        return np.arange(n)
    observations = np.asarray(observations)
    return np.flatnonzero(observations) if observations.dtype == bool else observations.astype(np.int64)


def gtsam_bal_graph(problem: BalProblem, cameras=None, points=None, observations=None):
    """(graph, values): one gtsam.GeneralSFMFactorCal3Bundler (unit noise) per observation.

    cameras (C, 9) / points (P, 3) default to the file's; ``observations`` (indices or a
    boolean mask) selects the factors. Camera keys are C(i), points P(j) (gtsam.symbol_shorthand).
    GTSAM's graph.error is ½Σ‖r‖², our cost. For an observation behind its camera the
    factor's projection fails its cheirality check and (gtsam 4.3.0, measured) contributes 0.
    """
    import gtsam
    from gtsam.symbol_shorthand import C, P

    cameras, points = _parameters(problem, cameras, points)
    rotations = so3.matrix_from_vector(cameras[:, :3])
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    noise = gtsam.noiseModel.Unit.Create(2)
    for i in range(len(cameras)):
        peer_from_world = _FLIP @ rotations[i]
        world_from_peer = gtsam.Pose3(gtsam.Rot3(peer_from_world.T), -peer_from_world.T @ (_FLIP @ cameras[i, 3:6]))
        calibration = gtsam.Cal3Bundler(cameras[i, 6], cameras[i, 7], cameras[i, 8], 0.0, 0.0)
        values.insert(C(i), gtsam.PinholeCameraCal3Bundler(world_from_peer, calibration))
    for j in range(len(points)):
        values.insert(P(j), np.asarray(points[j], dtype=np.float64))
    observed = problem.observed * np.array([1.0, -1.0])
    for k in _selection(problem, observations).tolist():
        graph.add(gtsam.GeneralSFMFactorCal3Bundler(observed[k], noise, C(int(problem.camera_index[k])), P(int(problem.point_index[k]))))
    return graph, values


def gtsam_bal_error(problem: BalProblem, cameras=None, points=None, observations=None) -> float:
    """GTSAM's graph.error(values) for the BAL problem (see :func:`gtsam_bal_graph`)."""
    graph, values = gtsam_bal_graph(problem, cameras, points, observations)
    return float(graph.error(values))


def colmap_reconstruction(problem: BalProblem, cameras=None, points=None, observations=None):
    """A pycolmap.Reconstruction of the BAL problem: one RADIAL camera (f, cx=0, cy=0, k1, k2)
    with a trivial rig and frame per BAL camera (ids i+1), cam_from_world = (F·R, F·t),
    keypoints (u, −v) and a 3D point per BAL point that keeps an observation.

    Returns (reconstruction, {point3D_id: BAL point index})."""
    import pycolmap

    cameras, points = _parameters(problem, cameras, points)
    rotations = so3.matrix_from_vector(cameras[:, :3])
    selected = _selection(problem, observations)
    cam_index = problem.camera_index[selected].astype(np.int64)
    pt_index = problem.point_index[selected].astype(np.int64)
    keypoints = problem.observed[selected] * np.array([1.0, -1.0])
    order = np.argsort(cam_index, kind="stable")
    starts = np.searchsorted(cam_index[order], np.arange(len(cameras) + 1))
    extent = int(np.ceil(2.0 * np.max(np.abs(problem.observed), initial=1.0))) + 2
    rec = pycolmap.Reconstruction()
    point_ids = {}  # pycolmap point3D id -> BAL point index
    slot = np.empty(len(selected), dtype=np.int64)  # point2D index of each observation in its image
    for i in range(len(cameras)):
        f, k1, k2 = cameras[i, 6:9]
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="RADIAL", width=extent, height=extent, params=[f, 0.0, 0.0, k1, k2], camera_id=i + 1))
        rows = order[starts[i] : starts[i + 1]]
        slot[rows] = np.arange(len(rows))
        image = pycolmap.Image(name=f"camera_{i}", keypoints=keypoints[rows], camera_id=i + 1, image_id=i + 1)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(_FLIP @ rotations[i]), _FLIP @ cameras[i, 3:6])
        rec.add_image_with_trivial_frame(image, pose)
    by_point = np.argsort(pt_index, kind="stable")
    point_starts = np.searchsorted(pt_index[by_point], np.arange(len(points) + 1))
    for j in range(len(points)):
        rows = by_point[point_starts[j] : point_starts[j + 1]]
        if rows.size == 0:
            continue
        track = pycolmap.Track()
        for k in rows.tolist():
            track.add_element(int(cam_index[k]) + 1, int(slot[k]))
        point_ids[rec.add_point3D(np.asarray(points[j], dtype=np.float64), track)] = j
    return rec, point_ids


@dataclass(frozen=True)
class PycolmapRun:
    """Ceres via pycolmap: costs (½Σr²), steps, time of adjuster creation + solve, parameters."""

    initial_cost: float
    final_cost: float
    iterations: int
    seconds: float
    termination: str
    cameras: np.ndarray
    points: np.ndarray


def _solver_options(options, function_tolerance, gradient_tolerance, parameter_tolerance, max_iterations):
    import pycolmap

    ceres = options.ceres
    ceres.auto_select_solver_type = False
    ceres.loss_function_type = pycolmap.LossFunctionType.TRIVIAL
    solver = ceres.solver_options
    solver.linear_solver_type = type(solver.linear_solver_type).DENSE_SCHUR  # pycolmap._core.pyceres
    solver.num_threads = 1
    solver.function_tolerance = function_tolerance
    solver.gradient_tolerance = gradient_tolerance
    solver.parameter_tolerance = parameter_tolerance
    solver.max_num_iterations = max_iterations
    solver.minimizer_progress_to_stdout = False
    ceres.solver_options = solver
    options.ceres = ceres


def run_pycolmap(
    problem: BalProblem,
    cameras=None,
    points=None,
    observations=None,
    function_tolerance=1e-6,
    gradient_tolerance=1e-10,
    parameter_tolerance=1e-8,
    max_iterations=100,
) -> PycolmapRun:
    """Bundle-adjust the BAL problem with pycolmap's Ceres adjuster: DENSE_SCHUR, one thread,
    no loss, focal length and k1, k2 refined, principal point fixed, no camera or gauge fixed.
    Returns the final parameters in BAL conventions ((C, 9) cameras, (P, 3) points)."""
    import pycolmap

    cameras, points = _parameters(problem, cameras, points)
    rec, point_ids = colmap_reconstruction(problem, cameras, points, observations)
    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    options.refine_focal_length = True
    options.refine_extra_params = True
    options.refine_principal_point = False
    _solver_options(options, function_tolerance, gradient_tolerance, parameter_tolerance, max_iterations)
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    t0 = time.perf_counter()
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(options, config, rec)
    summary = adjuster.solve().ceres_summary
    seconds = time.perf_counter() - t0
    final_cameras = np.array(cameras, dtype=np.float64, copy=True)
    final_points = np.array(points, dtype=np.float64, copy=True)
    for i in range(len(cameras)):
        pose = rec.image(i + 1).cam_from_world()
        params = rec.camera(i + 1).params
        final_cameras[i, :3] = so3.vector_from_matrix(_FLIP @ pose.rotation.matrix())
        final_cameras[i, 3:6] = _FLIP @ pose.translation
        final_cameras[i, 6:9] = [params[0], params[3], params[4]]
    for point_id, point in rec.points3D.items():
        final_points[point_ids[point_id]] = point.xyz
    return PycolmapRun(
        initial_cost=float(summary.initial_cost),
        final_cost=float(summary.final_cost),
        iterations=int(summary.num_successful_steps + summary.num_unsuccessful_steps),
        seconds=seconds,
        termination=str(summary.termination_type),
        cameras=final_cameras,
        points=final_points,
    )
