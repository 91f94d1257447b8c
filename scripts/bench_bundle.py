"""Bench the Schur bundle solver against Ceres (via pycolmap): the aerial block, BAL problems.

    python scripts/bench_bundle.py [--photos 1600 --observations 480000 --seed 1600]
    python scripts/bench_bundle.py --bal FILE
    python scripts/bench_bundle.py --bal-synthetic [--seed S]
    python scripts/bench_bundle.py --scale [--sizes 400 1600 6400 --rounds 3]  (scripts/bench_scale.py)

Without --bal: the aerial-style block of dgeo_graph.datasets.aerial scaled to ~1 600 photos /
~480 000 observations (tie points only besides its 10 control points), started from the INS/
GNSS chain with zero misalignment and lever arm and tie points triangulated from it (the
integrated bundle's start values). The *plain* bundle adjusts the photos' poses
(cam_from_world) and the tie points with the control points fixed (COLMAP: constant points),
unweighted pixels, PINHOLE camera with fixed intrinsics, by our solver (`solve_bundle`) and by
pycolmap's Ceres adjuster (SPARSE_SCHUR, 1 and 2 threads, auto_select_solver_type off); the
*integrated* one is `adjust_bundle` on the same block with its INS/GNSS records (tie points,
GNSS + lever arm, INS attitude, boresight, weighted control). One JSON line.

--bal FILE: the file's problem (poses, points, every camera's f, k1, k2) by both, pycolmap with
DENSE_SCHUR or SPARSE_SCHUR as our solver picks dense or sparse, one thread; on the observations
in front of their camera at the start (pycolmap's cost functor zeroes the others, ours drops
them). --bal-synthetic writes three seeded BAL files (a random ring scene and two from the aerial
block, all with Snavely's radial model) and benches each: one JSON line per file.

Tolerances everywhere (Ceres' defaults): function 1e-6, gradient 1e-10, parameter 1e-8, at most
100 iterations. Times are wall seconds in this process of the solve alone (ours: solve_bundle
with its set-up; pycolmap: adjuster creation + solve; building the Reconstruction excluded, as
building our arrays is), with the process CPU seconds beside them (`*_cpu_s`): on a busy
machine the wall time is mostly waiting. Costs are ½Σr² in px² over the same observations.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dgeo_graph import conventions
from dgeo_graph.estimate.bundle import so3
from dgeo_graph.estimate.bundle.models import BalModel, PinholePoseModel
from dgeo_graph.estimate.bundle.peers import colmap_reconstruction
from dgeo_graph.estimate.bundle.reduced import ReducedStructure
from dgeo_graph.estimate.bundle.schur import SolverOptions, solve_bundle
from dgeo_graph.io.bal import BalFormatError, read_bal

DEFAULT = Path(__file__).resolve().parent.parent / "tests" / "data" / "bal" / "problem-49-7776-pre.txt"


def trust_region_radius(text: str) -> float:
    """argparse type of ``--radius``: a first trust-region radius, a positive finite number."""
    value = float(text)
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {value}")
    return value


TOLERANCES = dict(function_tolerance=1e-6, gradient_tolerance=1e-10, parameter_tolerance=1e-8)
_FLIP = np.diag([1.0, -1.0, -1.0])  # BAL's camera (looking down -z) <-> COLMAP's (+z)


def _timed(call):
    """(result, wall seconds, process CPU seconds) of call()."""
    wall, cpu = time.perf_counter(), time.process_time()
    out = call()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def _relative(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


# ---- pycolmap ----------------------------------------------------------------------------


def ceres_solve(rec, config, linear_solver="SPARSE_SCHUR", threads=1, max_iterations=100, refine_intrinsics=False, radius=None):
    """pycolmap's Ceres bundle adjuster on ``rec`` (edited in place) with explicit options:
    no loss, auto_select_solver_type off, ``linear_solver`` on ``threads`` threads, the module's
    tolerances; f, k1, k2 refined when ``refine_intrinsics`` (principal point never); the first
    trust-region radius ``radius`` (None: Ceres' default, 1e4).
    Returns (summary, wall s, cpu s) of adjuster creation + solve."""
    import pycolmap

    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    options.refine_focal_length = options.refine_extra_params = bool(refine_intrinsics)
    options.refine_principal_point = False
    ceres = options.ceres
    ceres.auto_select_solver_type = False
    ceres.loss_function_type = pycolmap.LossFunctionType.TRIVIAL
    solver = ceres.solver_options
    solver.linear_solver_type = getattr(type(solver.linear_solver_type), linear_solver)
    solver.num_threads = int(threads)
    solver.function_tolerance = TOLERANCES["function_tolerance"]
    solver.gradient_tolerance = TOLERANCES["gradient_tolerance"]
    solver.parameter_tolerance = TOLERANCES["parameter_tolerance"]
    solver.max_num_iterations = int(max_iterations)
    if radius is not None:
        solver.initial_trust_region_radius = float(radius)
    solver.minimizer_progress_to_stdout = False
    ceres.solver_options = solver
    options.ceres = ceres
    summary, wall, cpu = _timed(lambda: pycolmap.create_default_ceres_bundle_adjuster(options, config, rec).solve().ceres_summary)
    return summary, wall, cpu


def steps(summary) -> int:
    return int(summary.num_successful_steps + summary.num_unsuccessful_steps)


# ---- the aerial block --------------------------------------------------------------------


def aerial_problem(sim):
    """The integrated bundle's BundleProblem of an aerial simulation (GNSS and INS sigmas as
    simulated, control weighted by its simulated sigma, e and l estimated from zero)."""
    from dgeo_graph.estimate.bundle.integrated import BundleProblem

    frame, ins, obs = sim.object_frame, sim.ins, sim.observations
    photo_ids = tuple(str(i) for i in ins.ids)
    where = {p: k for k, p in enumerate(photo_ids)}
    ids, obs_point = np.unique(obs.point_ids.astype(str), return_inverse=True)
    slot = {p: k for k, p in enumerate(ids)}
    role = np.full(len(ids), "tie", dtype=object)
    xyz = np.full((len(ids), 3), np.nan)
    cov = np.zeros((len(ids), 3, 3))
    for k, p in enumerate(sim.points.ids):
        q = slot[str(p)]
        role[q], xyz[q], cov[q] = sim.points.role[k], sim.points.object[k], np.diag(sim.points.sigma[k] ** 2)
    return BundleProblem(
        photo_ids=photo_ids,
        convention=conventions.get(sim.system),
        mounting_deg=sim.mounting_deg,
        camera=sim.camera,
        frame=frame,
        reference_object=frame.object_coordinates(ins.lat, ins.lon, ins.height),
        roll=np.asarray(ins.roll),
        pitch=np.asarray(ins.pitch),
        heading=np.asarray(ins.heading),
        object_from_nav=frame.object_from_nav(ins.lat, ins.lon),
        ins_angle_cov=np.einsum("ni,ij->nij", np.asarray(ins.sigma) ** 2, np.eye(3)),
        position_cov=np.einsum("ni,ij->nij", sim.position_sigma**2, np.eye(3)),
        obs_image=np.array([where[str(i)] for i in obs.image_ids]),
        obs_point=obs_point.ravel(),
        pixels=np.asarray(obs.pixels, float),
        pixel_sigma=np.asarray(obs.sigma, float),
        point_ids=tuple(ids),
        point_role=role,
        point_object=xyz,
        point_cov=cov,
        misalignment=np.zeros(3),
        lever_arm=np.zeros(3),
        estimate=frozenset({"misalignment", "lever-arm"}),
    )


@dataclass(frozen=True)
class PlainBlock:
    """Poses + tie points + fixed control points: cameras (C, 6) cam_from_world [w, t],
    intrinsics [fx, fy, cx, cy], points (P, 3) start; tie observations (camera, point, pixel);
    control observations (camera, control index, pixel) of the fixed control (K, 3)."""

    cameras: np.ndarray
    intrinsics: np.ndarray
    points: np.ndarray
    camera_index: np.ndarray
    point_index: np.ndarray
    pixels: np.ndarray
    control: np.ndarray
    control_camera: np.ndarray
    control_index: np.ndarray
    control_pixels: np.ndarray
    width: int
    height: int

    @property
    def num_observations(self) -> int:
        return len(self.camera_index) + len(self.control_camera)


def plain_block(problem) -> PlainBlock:
    """The plain bundle of ``problem`` from the integrated bundle's start values (pinhole only)."""
    from dgeo_graph.estimate.bundle.start import start_values

    sv = start_values(problem)
    boresight, lever = so3.matrix_from_vector(sv.globals_full[:3]), sv.globals_full[3:]
    body = so3.matrix_from_vector(sv.cameras[:, :3])
    cameras = np.hstack([so3.vector_from_matrix(boresight @ body), (sv.cameras[:, 3:6] - lever) @ boresight.T])
    role = np.asarray(problem.point_role).astype(str)
    keep = sv.var_obs[role[problem.obs_point[sv.var_obs]] == "tie"]
    tie_slots = np.unique(sv.point_slot[problem.obs_point[keep]])
    renumber = np.full(len(sv.points), -1)
    renumber[tie_slots] = np.arange(len(tie_slots))
    control = np.flatnonzero(role == "control")
    where = np.full(len(role), -1)
    where[control] = np.arange(len(control))
    fixed = np.flatnonzero(role[problem.obs_point] == "control")
    return PlainBlock(
        cameras=cameras,
        intrinsics=sv.intrinsics,
        points=sv.points[tie_slots],
        camera_index=problem.obs_image[keep],
        point_index=renumber[sv.point_slot[problem.obs_point[keep]]],
        pixels=problem.pixels[keep],
        control=np.asarray(problem.point_object, float)[control],
        control_camera=problem.obs_image[fixed],
        control_index=where[problem.obs_point[fixed]],
        control_pixels=problem.pixels[fixed],
        width=int(problem.camera.width),
        height=int(problem.camera.height),
    )


class FixedPointObservations:
    """Pixels of fixed points as a prior block on the cameras: r = π(camera, X) − u (px)."""

    def __init__(self, model, camera_index, points, pixels):
        self.model, self.camera_index = model, np.asarray(camera_index, dtype=np.int64)
        self.points, self.pixels = np.asarray(points, float), np.asarray(pixels, float)
        self._index = np.arange(len(self.points))

    def residuals(self, cameras, globals_):
        return self.model.project(cameras, self.points, globals_, self.camera_index, self._index)[0].T - self.pixels

    def linearize(self, cameras, globals_):
        pixels, _, j_camera, _, _ = self.model.linearize(cameras, self.points, globals_, self.camera_index, self._index)
        return self.camera_index, pixels.T - self.pixels, np.ascontiguousarray(j_camera.transpose(2, 0, 1)), None


def solve_plain(block: PlainBlock, max_iterations=100):
    """Our solver on the plain block: (BundleResult, wall s, cpu s)."""
    model = PinholePoseModel(block.intrinsics)
    prior = FixedPointObservations(model, block.control_camera, block.control[block.control_index], block.control_pixels)
    options = SolverOptions(max_iterations=max_iterations, **TOLERANCES)
    return _timed(
        lambda: solve_bundle(model, block.cameras, block.points, block.camera_index, block.point_index, block.pixels, priors=[prior], options=options)
    )


def plain_reconstruction(block: PlainBlock):
    """(pycolmap.Reconstruction, BundleAdjustmentConfig) of the plain block: one PINHOLE camera,
    a trivial rig and frame per photo, a 3D point per tie and control point, control constant."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=block.width, height=block.height, params=list(block.intrinsics), camera_id=1))
    cams = np.concatenate([block.camera_index, block.control_camera])
    pts = np.concatenate([block.point_index, len(block.points) + block.control_index])
    pixels = np.concatenate([block.pixels, block.control_pixels])
    order = np.argsort(cams, kind="stable")
    starts = np.searchsorted(cams[order], np.arange(len(block.cameras) + 1))
    slot = np.empty(len(cams), dtype=np.int64)
    rotation = so3.matrix_from_vector(block.cameras[:, :3])
    for i in range(len(block.cameras)):
        rows = order[starts[i] : starts[i + 1]]
        slot[rows] = np.arange(len(rows))
        image = pycolmap.Image(name=f"photo_{i}", keypoints=pixels[rows], camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(rotation[i]), block.cameras[i, 3:6]))
    xyz = np.vstack([block.points, block.control])
    by_point = np.argsort(pts, kind="stable")
    bounds = np.searchsorted(pts[by_point], np.arange(len(xyz) + 1))
    config = pycolmap.BundleAdjustmentConfig()
    for j in range(len(xyz)):
        rows = by_point[bounds[j] : bounds[j + 1]].tolist()
        track = pycolmap.Track([pycolmap.TrackElement(int(cams[k]) + 1, int(slot[k])) for k in rows])
        point_id = rec.add_point3D(xyz[j], track)
        if j >= len(block.points):
            config.add_constant_point(point_id)
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    return rec, config


def aerial_simulation(n_photos=1600, n_observations=480_000, seed=1600):
    from dgeo_graph.datasets.aerial import scaled_aerial_parameters, simulate_aerial

    return simulate_aerial(np.random.default_rng(seed), check_points=False, **scaled_aerial_parameters(n_photos, n_observations))


def bench_aerial(n_photos=1600, n_observations=480_000, seed=1600, threads=(1, 2), integrated=True) -> dict:
    """The aerial block's JSON record (see the module docstring)."""
    import pycolmap

    problem = aerial_problem(aerial_simulation(n_photos, n_observations, seed))
    block = plain_block(problem)
    ours, ours_s, ours_cpu = solve_plain(block)
    record = dict(
        n_images=len(block.cameras),
        n_observations=block.num_observations,
        n_points=len(block.points),
        n_control=len(block.control),
        load_average_1min=round(os.getloadavg()[0], 2),
    )
    rec, config = plain_reconstruction(block)
    peers = {}
    for count in threads:
        summary, wall, cpu = ceres_solve(pycolmap.Reconstruction(rec), config, "SPARSE_SCHUR", count)
        peers[count] = (summary, wall, cpu)
    best = min(peers, key=lambda k: peers[k][1])
    summary, peer_s, peer_cpu = peers[best]
    record.update(
        ours_plain_s=round(ours_s, 3),
        ours_plain_cpu_s=round(ours_cpu, 3),
        pycolmap_s=round(peer_s, 3),
        pycolmap_cpu_s=round(peer_cpu, 3),
        pycolmap_threads=best,
        ratio_plain=round(ours_s / peer_s, 4),
        ratio_plain_cpu=round(ours_cpu / peer_cpu, 4),
        pycolmap_s_by_threads={str(k): round(v[1], 3) for k, v in peers.items()},
        iterations_ours_plain=ours.iterations,
        iterations_pycolmap=steps(summary),
        ours_plain_initial_cost=ours.initial_cost,
        pycolmap_initial_cost=float(summary.initial_cost),
        ours_plain_final_cost=ours.final_cost,
        pycolmap_final_cost=float(summary.final_cost),
        plain_costs_equal=_relative(ours.final_cost, float(summary.final_cost)) <= 1e-6,
        ours_plain_dropped=ours.num_observations_dropped,
        ours_plain_phases={k: round(v, 3) for k, v in ours.timings.items()},
    )
    if integrated:
        record.update(bench_integrated(problem, ours_s))
    return record


def bench_integrated(problem, plain_s: float) -> dict:
    """adjust_bundle on the block: wall/CPU time, iterations, final cost, overhead over plain_s."""
    from dgeo_graph.estimate.bundle.integrated import BundleOptions, adjust_bundle

    result, wall, cpu = _timed(lambda: adjust_bundle(problem, BundleOptions()))
    return dict(
        ours_integrated_s=round(wall, 3),
        ours_integrated_cpu_s=round(cpu, 3),
        integrated_overhead=round(wall / plain_s - 1.0, 4),
        iterations_ours_integrated=result.iterations,
        ours_integrated_final_cost=float(result.cost_history[-1]),
        integrated_termination=result.termination,
        integrated_s0=round(float(result.s0), 4),
        integrated_warnings=list(result.warnings),
    )


# ---- BAL ---------------------------------------------------------------------------------


def write_bal(path, cameras, points, camera_index, point_index, observed) -> None:
    """Write a BAL file: header, observations ``camera point x y``, 9 numbers per camera and
    3 per point one a line, every number with 17 significant digits (reads back exactly)."""
    cameras, points, observed = (np.asarray(a, dtype=np.float64) for a in (cameras, points, observed))
    with open(path, "w") as out:
        out.write(f"{len(cameras)} {len(points)} {len(observed)}\n")
        out.writelines(f"{int(c)} {int(p)} {x:.17g} {y:.17g}\n" for c, p, x, y in zip(camera_index.tolist(), point_index.tolist(), *observed.T.tolist()))
        out.writelines(f"{v:.17g}\n" for v in np.concatenate([cameras.ravel(), points.ravel()]).tolist())


def _bal_observe(rng, cameras, points, camera_index, point_index, sigma_px):
    """Snavely's model at the true parameters plus Gaussian pixel noise."""
    pixels, depth = BalModel().project(cameras, points, np.zeros(0), camera_index, point_index)
    assert np.all(depth > 0)
    return pixels.T + rng.normal(0.0, sigma_px, (len(camera_index), 2))


def _bal_start(rng, cameras, points, rotation=2e-3, translation=0.02, focal=0.005, point=0.02, scale=1.0):
    """Start parameters: truth perturbed (rotation [rad], translation and point offsets as a
    fraction of ``scale``, focal length relative, k1 = k2 = 0)."""
    start = np.array(cameras, dtype=np.float64, copy=True)
    start[:, :3] = so3.compose_left(rng.normal(0.0, rotation, (len(start), 3)), start[:, :3])
    start[:, 3:6] += rng.normal(0.0, translation * scale, (len(start), 3))
    start[:, 6] *= 1.0 + rng.normal(0.0, focal, len(start))
    start[:, 7:9] = 0.0
    return start, points + rng.normal(0.0, point * scale, points.shape)


def ring_scene_bal(rng, n_cameras=40, n_points=4000, focal=800.0, sigma_px=0.5):
    """A random scene in BAL form: cameras on a ring of radius 20 around a ball of points
    (radius 5), each looking at the centre with jitter, k1 ≈ −0.08, k2 ≈ 0.01; a point is seen
    by the cameras it lies in front of within 30° of their axis, keeping each ray with
    probability 0.2. Returns (start cameras (C, 9), start points, camera_index, point_index, observed)."""
    angle = np.linspace(0.0, 2.0 * np.pi, n_cameras, endpoint=False)
    centres = np.column_stack([20.0 * np.cos(angle), 20.0 * np.sin(angle), rng.normal(0.0, 1.0, n_cameras)])
    forward = -centres / np.linalg.norm(centres, axis=1)[:, None] + rng.normal(0.0, 0.03, (n_cameras, 3))
    forward /= np.linalg.norm(forward, axis=1)[:, None]
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right, axis=1)[:, None]
    rotation = np.stack([right, np.cross(-forward, right), -forward], axis=1)  # rows x, y, z (z = -forward)
    cameras = np.hstack(
        [
            so3.vector_from_matrix(rotation),
            -np.einsum("nij,nj->ni", rotation, centres),
            np.column_stack([focal * (1 + rng.normal(0, 0.01, n_cameras)), rng.normal(-0.08, 0.01, n_cameras), rng.normal(0.01, 0.002, n_cameras)]),
        ]
    )
    direction = rng.normal(size=(n_points, 3))
    points = direction / np.linalg.norm(direction, axis=1)[:, None] * 5.0 * rng.uniform(0, 1, (n_points, 1)) ** (1 / 3)
    rel = points[None, :, :] - centres[:, None, :]
    cos = np.einsum("cpi,ci->cp", rel, forward) / np.linalg.norm(rel, axis=2)
    cam, pt = np.nonzero((cos > np.cos(np.radians(30.0))) & (rng.uniform(size=cos.shape) < 0.2))
    seen = np.bincount(pt, minlength=n_points) >= 2
    keep = seen[pt]
    renumber = np.cumsum(seen) - 1
    cam, pt, points = cam[keep], renumber[pt[keep]], points[seen]
    observed = _bal_observe(rng, cameras, points, cam, pt, sigma_px)
    return (*_bal_start(rng, cameras, points, rotation=5e-3, point=0.05), cam, pt, observed)


def aerial_bal(rng, photos_per_strip=(12,) * 4, n_points=3000, sigma_px=0.5):
    """The aerial block in BAL form: the simulator's true poses (COLMAP cam_from_world turned to
    BAL's −z camera) and points and its image/point pairs, Snavely's model with the DCS 460's f
    and a mild radial distortion (k1 = −0.02, k2 = 0.001), pixels from the principal point; points
    seen once left out."""
    from dgeo_graph.datasets.aerial import simulate_aerial

    sim = simulate_aerial(rng, photos_per_strip=photos_per_strip, n_points=n_points, check_points=False)
    rot, trans = sim.truth.cam_from_world
    where = {p: k for k, p in enumerate(sim.ins.ids)}
    ids, pt = np.unique(sim.observations.point_ids.astype(str), return_inverse=True)
    truth = {str(p): x for p, x in zip(sim.truth.point_ids, sim.truth.points_object)}
    points = np.array([truth[p] for p in ids])
    cam = np.array([where[str(i)] for i in sim.observations.image_ids])
    pt = pt.ravel()
    seen = np.bincount(pt, minlength=len(ids)) >= 2  # a control point seen once stays out
    keep = seen[pt]
    cam, pt, points = cam[keep], (np.cumsum(seen) - 1)[pt[keep]], points[seen]
    n = len(rot)
    cameras = np.hstack(
        [
            so3.vector_from_matrix(_FLIP @ rot),
            np.einsum("ij,nj->ni", _FLIP, trans),
            np.column_stack([np.full(n, sim.camera.focal), np.full(n, -0.02), np.full(n, 0.001)]),
        ]
    )
    observed = _bal_observe(rng, cameras, points, cam, pt, sigma_px)
    return (*_bal_start(rng, cameras, points, rotation=2e-4, translation=0.5, point=0.5), cam, pt, observed)


def bench_bal(path: Path, max_iterations: int = 100) -> dict:
    """Both solvers on the BAL file (see the module docstring); returns the JSON record."""
    problem = read_bal(path)
    options = SolverOptions(max_iterations=max_iterations, **TOLERANCES)
    args = (problem.camera_parameters(), problem.points, problem.camera_index, problem.point_index, problem.observed)
    ours, ours_s, ours_cpu = _timed(lambda: solve_bundle(BalModel(), *args, options=options))
    solver = ReducedStructure(
        np.sort(problem.camera_index[ours.used]),
        problem.point_index[ours.used][np.argsort(problem.camera_index[ours.used], kind="stable")],
        problem.num_cameras,
        problem.num_points,
        9,
        0,
    ).linear_solver
    rec, _ = colmap_reconstruction(problem, observations=ours.used)
    import pycolmap

    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    summary, peer_s, peer_cpu = ceres_solve(rec, config, "DENSE_SCHUR" if solver == "dense" else "SPARSE_SCHUR", 1, max_iterations, refine_intrinsics=True)
    return dict(
        problem=path.name,
        n_cameras=problem.num_cameras,
        n_points=problem.num_points,
        n_observations=problem.num_observations,
        initial_cost=ours.initial_cost,
        pycolmap_initial_cost=float(summary.initial_cost),
        ours_final_cost=ours.final_cost,
        pycolmap_final_cost=float(summary.final_cost),
        costs_equal=_relative(ours.final_cost, float(summary.final_cost)) <= 1e-6,
        linear_solver=solver,
        ours_s=round(ours_s, 4),
        pycolmap_s=round(peer_s, 4),
        ratio=round(ours_s / peer_s, 4),
        ours_cpu_s=round(ours_cpu, 4),
        pycolmap_cpu_s=round(peer_cpu, 4),
        ratio_cpu=round(ours_cpu / peer_cpu, 4),
        iterations_ours=ours.iterations,
        iterations_pycolmap=steps(summary),
        dropped_observations=ours.num_observations_dropped,
        load_average_1min=round(os.getloadavg()[0], 2),
    )


def synthetic_bal_files(folder, seed=2010) -> list:
    """Write the generated BAL problems into ``folder`` (a ring scene, the aerial block with 48
    and with 200 photos: the last on the sparse path); returns their paths."""
    rng = np.random.default_rng(seed)
    paths = []
    large = lambda rng: aerial_bal(rng, photos_per_strip=(25,) * 8, n_points=20_000)  # noqa: E731
    for name, make in (("ring", ring_scene_bal), ("aerial", aerial_bal), ("aerial", large)):
        cameras, points, cam, pt, observed = make(rng)
        path = Path(folder) / f"synthetic-{name}-{len(cameras)}-{len(points)}.txt"
        write_bal(path, cameras, points, cam, pt, observed)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bal", type=Path, default=None, help="BAL problem file (e.g. the test data's Ladybug-49)")
    parser.add_argument("--bal-synthetic", action="store_true", help="generate three BAL problems and bench them")
    parser.add_argument("--photos", type=int, default=1600)
    parser.add_argument("--observations", type=int, default=480_000)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--max-iterations", type=int, default=100)
    parser.add_argument("--scale", action="store_true", help="ours and Ceres over block sizes: scripts/bench_scale.py with the other options")
    args, rest = parser.parse_known_args(argv)
    if args.scale:
        import subprocess

        return subprocess.call([sys.executable, str(Path(__file__).resolve().parent / "bench_scale.py"), *rest])
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        if args.bal is not None:
            print(json.dumps(bench_bal(args.bal, args.max_iterations)))
        elif args.bal_synthetic:
            with tempfile.TemporaryDirectory() as folder:
                for path in synthetic_bal_files(folder, 2010 if args.seed is None else args.seed):
                    print(json.dumps(bench_bal(path, args.max_iterations)), flush=True)
        else:
            print(json.dumps(bench_aerial(args.photos, args.observations, 1600 if args.seed is None else args.seed)))
    except (OSError, BalFormatError) as error:
        print(f"bench_bundle: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
