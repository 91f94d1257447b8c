"""The integrated bundle (issue 9; /work/tools/bundle_contract.md): image observations, control
points, GNSS positions with lever arm, INS attitudes and the boresight in one adjustment.

Variables: body_from_object [w, t] per photo (the INS pose: X_ref = −Rᵀt), tie points,
weighted control points, and the free part of [b, l] (b = Log(cam_from_body), l the lever arm)
— a fixed misalignment or lever arm is no variable at all (held by
:class:`~.priors.IntegratedModel`), fixed control points (covariance 0) neither (their
observations are a prior block on the cameras). Observations: every image observation
(reprojection, the solver's vectorised pinhole rig model), a prior per weighted control
point, the GNSS reference point per photo, the INS attitude per photo (roll/pitch/heading
covariance S mapped to the left tangent of body_from_object: J·S·Jᵀ with
J = nav_from_body_tangent_from_angles).

With fixed intrinsics the observed pixels are undistorted once to the ideal pinhole and
whitened with L = diag(1/σ)·J_d, J_d = d(distorted)/d(undistorted) at the observation: the
weight is the pixel covariance propagated exactly to first order (the residual's mapping is
linearised at the measurement; for a pinhole camera it is the identity, and a noise-free
observation gives the same solution as the distorted model). With an estimated intrinsic
(``focal``, ``principal-point``, ``radial``, ``tangential``: self-calibration, :mod:`.selfcal`)
the intrinsics are further columns of the global block and the model projects into the
measured, distorted pixels (L = diag(1/σ)); GTSAM's calibrated projection factors are the
tests' check of that model, not the solver.

Robust kernels (Huber, Cauchy) act on the whitened 2-vector norm of each image observation
as iteratively re-weighted least squares. The covariances are the inverse normal matrix at
the solution with the stated sigmas (a priori), via :mod:`.covariance`; e = −Log(Mᵀ·R(b)),
M = diag(1,−1,−1)·image_from_body, with the exact Jacobian de/dδb = −J_l⁻¹(−e)·Mᵀ.

The result (:class:`~.adjustment.BundleAdjustment`: the adjusted EO, residuals, data
snooping, check points) is made from the solution in :mod:`.adjustment`; the level of the
snooping and the exclusion of blunders (``exclude_blunders``) are :mod:`.snooping`'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.errors import DataError, EstimationError
from dgeo_graph.estimate import statistics
from dgeo_graph.estimate.bundle import gnss_bias, latency, selfcal, snooping
from dgeo_graph.estimate.bundle._blas import blas_threads
from dgeo_graph.estimate.bundle.adjustment import BundleAdjustment, build_adjustment
from dgeo_graph.estimate.bundle.covariance import EIGEN_LIMIT, NormalSystem
from dgeo_graph.estimate.bundle.priors import AttitudePrior, FixedPointObservations, IntegratedModel, PositionPrior
from dgeo_graph.estimate.bundle.rig_checks import check_rig_determinacy
from dgeo_graph.estimate.bundle.rig_result import build_rig_adjustment
from dgeo_graph.estimate.bundle.rig_start import rig_priors, rig_start_values
from dgeo_graph.estimate.bundle.schur import SolverOptions, heap_reuse, solve_bundle
from dgeo_graph.estimate.bundle.start import StartValues, start_values
from dgeo_graph.estimate.bundle.start import ins_photos as start_ins_photos

__all__ = ["BundleProblem", "BundleOptions", "BundleAdjustment", "adjust_bundle", "ESTIMABLE", "ROBUST_THRESHOLD"]

ESTIMABLE = frozenset({"misalignment", "lever-arm", *selfcal.INTRINSIC_GROUPS})
#: default kernel threshold k on the whitened 2-vector norm: the 95 % point of a chi
#: distribution with 2 degrees of freedom (sqrt 5.99)
ROBUST_THRESHOLD = 2.45
#: IRLS: re-weighting stops when no weight changes by more than this
IRLS_TOLERANCE = 1e-6
IRLS_MAX = 30
#: the level data snooping tests the image observations at unless told otherwise (as calibrate's)
DEFAULT_SNOOPING_LEVEL = "block"
BLOCK_ALPHA = statistics.BLOCK_ALPHA


@dataclass(frozen=True)
class BundleProblem:
    """The integrated bundle's input (contract: /work/tools/bundle_contract.md)."""

    photo_ids: tuple
    convention: object
    mounting_deg: int
    camera: object
    frame: object
    reference_object: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    heading: np.ndarray
    object_from_nav: np.ndarray
    ins_angle_cov: np.ndarray
    position_cov: np.ndarray | None
    obs_image: np.ndarray
    obs_point: np.ndarray
    pixels: np.ndarray
    pixel_sigma: np.ndarray
    point_ids: tuple
    point_role: np.ndarray
    point_object: np.ndarray
    point_cov: np.ndarray
    misalignment: np.ndarray
    lever_arm: np.ndarray
    estimate: frozenset
    robust: str | None = None
    robust_threshold: float | None = None
    settings: dict = field(default_factory=dict)
    #: photos with GNSS/INS terms (N,) bool (None: all), given start poses and points, which start ("ins" | "given"): :mod:`.start`
    ins_photos: np.ndarray | None = None
    start_poses: tuple | None = None
    start_points: np.ndarray | None = None
    start: str = "ins"
    #: several cameras on the INS (:class:`.rig.Rig`: each camera's lens, mounting, start e and l
    #: and what is estimated of it; which photo is which camera and exposure); None: one camera,
    #: the fields ``camera``, ``mounting_deg``, ``misalignment``, ``lever_arm``, ``estimate`` above
    rig: object | None = None
    #: the GNSS shift (and drift) parameters (:class:`.gnss_bias.GnssBias`); None: the GNSS
    #: positions are unbiased
    gnss_bias: object | None = None
    #: the time offset between exposures and GNSS/INS as a parameter (:class:`.latency.Latency`:
    #: the trajectory's velocity and rate at each photo); None: no offset
    latency: object | None = None


@dataclass(frozen=True)
class BundleOptions:
    """``snooping``: Baarda's data snooping of the image observations, at ``snooping_level``
    (:data:`~dgeo_graph.estimate.statistics.SNOOPING_LEVELS`: ``block``, the default, Šidák's
    level for the whole block with α_block = ``block_alpha``, or ``per-test``, Baarda's 3.29)
    on m = the normalised-residual components tested; ``blunder_threshold`` (a critical |w|)
    overrides the level, as calibrate's. ``exclude_blunders``: re-adjust without the flagged
    image observations, one at a time, worst first (:mod:`.snooping`). ``threads``: the LM's
    sparse path on that many threads (:attr:`.schur.SolverOptions.threads`; 1 gives the same
    bits as before there were threads)."""

    max_iterations: int = 100
    blunder_threshold: float | None = None  # None: the level's critical value
    #: the precision of the photos and control points (:mod:`.precision`; ``points_precision``:
    #: of every adjusted point too): off by default (a library call pays nothing for it)
    precision: bool = False
    points_precision: bool = False
    snooping: bool = True
    snooping_level: str = DEFAULT_SNOOPING_LEVEL
    exclude_blunders: bool = False
    block_alpha: float = BLOCK_ALPHA
    threads: int = 1
    #: the LM's first trust-region radius (Jacobi-scaled; damping D/radius): 1e8, almost
    #: Gauss–Newton, because the start values are georeferenced (:mod:`.start`). Ceres'
    #: 1e4 (:class:`.schur.SolverOptions`) grows by at most 3× a step, so the block's weak,
    #: long-wavelength modes stay damped for several steps more: 7 → 4 iterations at 396
    #: photos, 8 → 4 at 1 608 (the same minimum; a bad step shrinks the radius as in Ceres)
    initial_trust_region_radius: float = 1e8

    def level(self, tests: int):
        """The :class:`~dgeo_graph.estimate.statistics.SnoopingLevel` of ``tests`` components."""
        return statistics.snooping_level(self.snooping_level, tests, self.block_alpha, self.blunder_threshold)


def _sqrt_information(cov):
    """L with LᵀL = cov⁻¹ (…, k, k): the inverse of the lower Cholesky factor."""
    chol = np.linalg.cholesky(cov)
    return np.linalg.inv(chol)


def _kernel_weights(norm, kernel, k):
    if kernel == "huber":
        return np.where(norm <= k, 1.0, k / np.maximum(norm, 1e-300))
    return 1.0 / (1.0 + (norm / k) ** 2)


def extra_size(problem) -> int:
    """The global entries after the free calibration: a GNSS bias's, then the time offset's."""
    return (0 if problem.gnss_bias is None else problem.gnss_bias.size) + (0 if problem.latency is None else 1)


def _ins_priors(problem, sv, dg) -> list:
    """The INS attitude and GNSS position rows of the photos with GNSS/INS terms, with the
    columns of a GNSS bias (:mod:`.gnss_bias`) and a time offset (:mod:`.latency`) where the
    problem has them, and the prior of the bias's σ."""
    ins, nf = sv.ins_photos, len(sv.free)
    bias, lat = problem.gnss_bias, problem.latency
    column = dg - 1  # the time offset's entry, the last
    photo = np.arange(len(problem.photo_ids)) if sv.rig is None else sv.rig.exposure_photo  # the record of each pose block
    attitude = (sv.ins_body_from_object[ins], sv.attitude_sqrt_info[ins])
    if lat is None or lat.rate is None:
        priors = [AttitudePrior(ins, *attitude)]
    else:
        priors = [latency.LatencyAttitudePrior(ins, *attitude, np.asarray(lat.rate, float)[photo], column, dg)]
    if sv.position_sqrt_info is not None:
        reference = np.asarray(problem.reference_object if sv.reference is None else sv.reference)
        args = (ins, reference[ins], sv.position_sqrt_info[ins])
        if bias is None and lat is None:
            priors.append(PositionPrior(*args))
        else:
            design = np.zeros((len(ins), 3, dg))
            if bias is not None:
                design += gnss_bias.bias_design(bias, photo[ins], nf, dg)
                priors += gnss_bias.bias_priors(bias, nf, dg)
            if lat is not None:
                design += latency.position_design(lat, photo[ins], column, dg)
            priors.insert(1, gnss_bias.BiasedPositionPrior(*args, design))
    return priors


class _Graph:
    """The solver's arrays, model and priors for one problem and its start values."""

    def __init__(self, problem: BundleProblem, sv: StartValues):
        self.sv = sv
        n_var = len(sv.variable_points)
        rows = sv.var_obs  # image observations of variable points (indices into the problem)
        pseudo_cam, pseudo_pt, pseudo_l, pseudo_target = [], [], [], []
        for k, (slot, cov) in enumerate(zip(sv.weighted_slots, sv.weighted_cov)):
            lx = _sqrt_information(cov)
            target = lx @ sv.points[slot]
            cam = sv.weighted_camera[k]
            for r0, r1 in ((0, 1), (2, None)):
                pseudo_cam.append(cam)
                pseudo_pt.append(slot)
                rows_l = np.zeros((2, 3))
                rows_t = np.zeros(2)
                rows_l[0], rows_t[0] = lx[r0], target[r0]
                if r1 is not None:
                    rows_l[1], rows_t[1] = lx[r1], target[r1]
                pseudo_l.append(rows_l)
                pseudo_target.append(rows_t)
        block = problem.obs_image if sv.obs_block is None else sv.obs_block  # the pose block of each observation
        cam = np.concatenate([block[rows], np.asarray(pseudo_cam, dtype=np.int64)])
        pt = np.concatenate([sv.point_slot[problem.obs_point[rows]], np.asarray(pseudo_pt, dtype=np.int64)])
        is_pseudo = np.concatenate([np.zeros(len(rows), bool), np.ones(len(pseudo_cam), bool)])
        order = np.argsort(cam, kind="stable")
        self.order = order
        self.is_pseudo = is_pseudo[order]
        n = len(order)
        self.obs_of_row = np.full(n, -1)
        self.obs_of_row[~self.is_pseudo] = rows[order[~self.is_pseudo]]
        self.l0 = np.zeros((n, 2, 2))
        self.l0[~self.is_pseudo] = sv.whitening[self.obs_of_row[~self.is_pseudo]]
        self.ideal = np.zeros((n, 2))
        self.ideal[~self.is_pseudo] = sv.ideal[self.obs_of_row[~self.is_pseudo]]
        cam = np.asarray(cam[order], dtype=np.int64)
        base = None if sv.rig is None else sv.rig.model(np.concatenate([sv.rig.obs_head[rows], np.zeros(len(pseudo_cam), np.int64)])[order])
        self.model = IntegratedModel(sv.intrinsics, cam, pt[order], self.l0, self.is_pseudo, sv.globals_full, sv.free, base, extra_size(problem))
        pseudo_of_row = order[self.is_pseudo] - len(rows)  # the pseudo rows in the model's order
        self.model.pseudo_rows = np.asarray(pseudo_l, dtype=float).reshape(-1, 2, 3)[pseudo_of_row]
        self.model.pseudo_target = np.asarray(pseudo_target, dtype=float).reshape(-1, 2)[pseudo_of_row]
        self.fixed = None
        self.fixed_whitening = sv.whitening[sv.fixed_obs]  # L of the fixed points' observations
        if len(sv.fixed_obs):
            f = sv.fixed_obs
            fixed_base = None if sv.rig is None else sv.rig.model(sv.rig.obs_head[f])
            self.fixed = FixedPointObservations(self.model, block[f], sv.fixed_xyz, sv.ideal[f], self.fixed_whitening.copy(), fixed_base)
        # the per-observation pixels and L are held once from here, in the model's order (ideal,
        # l0) and for the fixed rows: the start values' copies in the problem's order go
        sv.ideal = sv.whitening = None
        self.priors = _ins_priors(problem, sv, self.model.global_dim)
        if self.fixed is not None:
            self.priors.append(self.fixed)
        self.n_var_points = n_var

    def observed(self):
        return self.model.observed(self.ideal)

    def start_globals(self):
        """The free globals' start values, then the extra entries' (a GNSS bias: 0)."""
        return np.concatenate([self.sv.globals_full[self.sv.free], np.zeros(self.model.n_extra)])

    def image_residual_norms(self, cameras, points, globals_):
        """Unweighted whitened norms of the image rows (model rows without pseudo, then fixed)."""
        pred, _ = self.model.base.project(cameras, points, self.model.full_globals(globals_), self.model.camera_index, self.model.point_index)
        v = pred.T - self.ideal
        norms = [np.linalg.norm(np.einsum("nij,nj->ni", self.l0, v), axis=1)[~self.is_pseudo]]
        if self.fixed is not None:
            rv, _ = self.fixed.raw_residuals(cameras, globals_)
            norms.append(np.linalg.norm(np.einsum("nij,nj->ni", self.fixed_whitening, rv), axis=1))
        return np.concatenate(norms)

    def set_weights(self, weights):
        n_model = int(np.count_nonzero(~self.is_pseudo))
        sq = np.sqrt(weights)
        w = self.l0.copy()
        w[~self.is_pseudo] *= sq[:n_model, None, None]
        self.model.sqrt_information = w
        if self.fixed is not None:
            self.fixed.sqrt_information = self.fixed_whitening * sq[n_model:, None, None]

    def variable_name(self, problem, col):
        c = len(self.sv.cameras)
        if self.sv.rig is not None:
            return self.sv.rig.variable_name(col, c, self.sv.free)
        if col < 6 * c:
            return f"the pose of photo {problem.photo_ids[col // 6]}"
        if col - 6 * c >= len(self.sv.free):
            j = col - 6 * c - len(self.sv.free)
            return problem.gnss_bias.parameter_name(j) if problem.gnss_bias is not None and j < problem.gnss_bias.size else "the time offset (latency)"
        g = int(self.sv.free[col - 6 * c])
        return "the misalignment" if g < 3 else (f"the lever arm {'xyz'[g - 3]}" if g < 6 else selfcal.parameter_name(g))


def _solve(graph: _Graph, problem: BundleProblem, options: BundleOptions, callback=None):
    """LM (and IRLS rounds for a robust kernel); returns (cameras, points, globals, info).
    ``callback(iteration, cost)`` after each accepted step, counted across the rounds."""
    sv = graph.sv
    solver_options = SolverOptions(
        max_iterations=options.max_iterations,
        function_tolerance=1e-12,
        parameter_tolerance=1e-12,
        gradient_tolerance=1e-14,
        threads=options.threads,
        initial_trust_region_radius=options.initial_trust_region_radius,
    )
    cams, pts, glob = sv.cameras, sv.points, graph.start_globals()
    history, iterations, weights = [], 0, None
    kernel = problem.robust
    k = problem.robust_threshold or ROBUST_THRESHOLD
    _, depth = graph.model.base.project(cams, pts, graph.model.full_globals(glob), graph.model.camera_index, graph.model.point_index)
    photo_of = graph.model.camera_index
    if graph.fixed is not None:
        depth = np.concatenate([depth, graph.fixed.raw_residuals(cams, glob)[1]])
        photo_of = np.concatenate([photo_of, graph.fixed.camera_index])
    behind = np.flatnonzero(~(depth > 0))
    if behind.size:
        pid = problem.photo_ids[photo_of[behind[0]]]
        raise EstimationError(
            f"{behind.size} image observation(s) lie behind their camera at the start values (first "
            f"in photo {pid}): check the INS attitude, mounting and system",
            photo_id=str(pid),
        )
    for _ in range(IRLS_MAX if kernel else 1):
        step = None if callback is None else (lambda i, cost, before=iterations: callback(before + i, cost))
        result = solve_bundle(
            graph.model,
            cams,
            pts,
            graph.model.camera_index,
            graph.model.point_index,
            graph.observed(),
            glob,
            graph.priors,
            solver_options,
            keep_linearization=not kernel,
            callback=step,
        )
        cams, pts, glob = result.cameras, result.points, result.globals_
        history += list(result.cost_history)
        iterations += result.iterations
        if not kernel:
            break
        new = _kernel_weights(graph.image_residual_norms(cams, pts, glob), kernel, k)
        change = np.inf if weights is None else float(np.max(np.abs(new - weights)))
        weights = new
        graph.set_weights(weights)
        if change < IRLS_TOLERANCE:
            break
    converged = result.termination in ("function_tolerance", "parameter_tolerance", "gradient_tolerance")
    # without a kernel the LM's last linearisation is the normal system's at the solution
    info = dict(history=history, iterations=iterations, termination=result.termination, converged=converged, cost=result.final_cost)
    solver = {
        key: float(getattr(solver_options, key)) for key in ("initial_trust_region_radius", "function_tolerance", "parameter_tolerance", "gradient_tolerance")
    }
    solver["max_iterations"] = int(solver_options.max_iterations)
    return cams, pts, glob, dict(info, linearization=result.linearization, solver=solver)


def adjust_bundle(problem: BundleProblem, options: BundleOptions = BundleOptions(), callback=None) -> BundleAdjustment:
    """The integrated bundle adjustment of ``problem``; see the module docstring.
    ``callback(iteration, cost)`` after each accepted LM step (a progress display).

    Errors (one line): no control and no GNSS (EstimationError, key ``points``), a photo
    with fewer than 3 observations (DataError, photo_id), an undetermined variable
    (EstimationError naming it)."""
    unknown = set(problem.estimate) - ESTIMABLE
    if unknown and problem.rig is None:
        raise DataError(f"cannot estimate {', '.join(sorted(unknown))}; choose from {', '.join(sorted(ESTIMABLE))}", key="estimate")
    if problem.robust not in (None, "huber", "cauchy"):
        raise DataError(f"unknown robust kernel {problem.robust!r}; expected huber or cauchy", key="robust")
    if problem.robust_threshold is not None and not problem.robust_threshold > 0:
        raise DataError(f"the robust threshold must be positive, not {problem.robust_threshold!r}", key="robust_threshold")
    if options.snooping_level not in statistics.SNOOPING_LEVELS:
        raise DataError(f"unknown snooping level {options.snooping_level!r}; expected one of {', '.join(statistics.SNOOPING_LEVELS)}", key="snooping_level")
    if options.blunder_threshold is not None and not options.blunder_threshold > 0:
        raise DataError(f"the blunder threshold must be positive, not {options.blunder_threshold!r}", key="blunder_threshold")
    if not (np.isfinite(options.initial_trust_region_radius) and options.initial_trust_region_radius > 0):
        raise DataError(
            f"the initial trust-region radius must be a positive number, not {options.initial_trust_region_radius!r}", key="initial_trust_region_radius"
        )
    if problem.rig is None:
        selfcal.check_camera_model(problem.estimate, problem.camera)
    if problem.gnss_bias is not None:
        gnss_bias.check_problem(problem)
    if problem.latency is not None:
        gnss_bias.check_extras_allowed(problem, "latency")
        latency.check_separable(problem.latency, start_ins_photos(problem), latency.lever_arm_free(problem))
    # idle OpenBLAS workers steal the core from the element-wise work (see _blas); the heap
    # setting keeps the large temporaries of start values, LM and covariances mapped (see schur)
    with blas_threads(1), heap_reuse():
        return _adjust(problem, options, callback)


def _adjust(problem, options, callback=None):
    """The adjustment, data snooping and (``exclude_blunders``) its exclusion rounds: :mod:`.snooping`."""
    return snooping.adjust_excluding(problem, options, _adjust_once, callback)


def _adjust_once(problem, options, callback=None, level=None):
    """One adjustment of ``problem`` and its data snooping at ``level`` (None: from its tests)."""
    sv = start_values(problem) if problem.rig is None else rig_start_values(problem)
    graph = _Graph(problem, sv)
    if problem.rig is not None:
        graph.priors += rig_priors(sv)
    point_names = [problem.point_ids[i] for i in sv.variable_points]

    def namer(col):
        return graph.variable_name(problem, col)

    if 6 * len(sv.cameras) + len(sv.free) <= EIGEN_LIMIT:
        # an undetermined variable is named before the LM runs (for big blocks only after it:
        # the check builds and factors the reduced system, as much as two LM iterations)
        check = NormalSystem(graph.model, graph.observed().T, sv.cameras, sv.points, graph.start_globals(), graph.priors)
        check.check_points(point_names)
        if problem.rig is not None:
            check.check_determinacy(namer)
        else:
            selfcal.check_determinacy(check, graph.model, graph.priors, (sv.cameras, sv.points, graph.start_globals()), sv.free, namer)
    cams, pts, glob, info = _solve(graph, problem, options, callback)
    normal = NormalSystem(graph.model, graph.observed().T, cams, pts, glob, graph.priors, info.pop("linearization"))
    normal.check_points(point_names)
    if problem.rig is not None:
        normal.check_determinacy(namer)
        check_rig_determinacy(normal, graph, (cams, pts, glob), sv.warnings)
    else:
        selfcal.check_determinacy(normal, graph.model, graph.priors, (cams, pts, glob), sv.free, namer, sv.warnings, problem.camera)
    snoop = normal
    if problem.robust and options.snooping:
        # residuals at the robust estimate, cofactors of least squares (as the angle-level
        # snooping): a down-weighted blunder then stands out
        graph.set_weights(np.ones(len(sv.var_obs) + len(sv.fixed_obs)))
        snoop = NormalSystem(graph.model, graph.observed().T, cams, pts, glob, graph.priors)
        snoop.check_points(point_names)
        snoop.check_determinacy(namer)
    build = build_adjustment if problem.rig is None else build_rig_adjustment
    return build(problem, options, graph, (normal, snoop), cams, pts, glob, info, level)
