"""The rigorous misalignment calibration: an angle-level GTSAM factor graph (DESIGN.md §4.2).

Model, for photos i = 1..n of a :class:`~dgeo_graph.calibration.CalibrationProblem`:

* variables: the camera attitude ``image_from_object_i`` (C_E^B), the INS attitude
  ``nav_from_body_i`` (C_b^ni), and one misalignment ``camera_body_from_body`` =
  exp(-[e]x) (the *exact* rotation; e has the sign of paper eq. 4);
* a boresight factor per photo, the chain of DESIGN.md §2 as a hard constraint
  (:func:`dgeo_graph.factors.boresight_factor`);
* a prior per photo from the INS roll, pitch, heading and one from the bundle's phi, omega,
  kappa, their angle standard deviations (or the bundle's 3x3 covariance) mapped into the
  variables' tangent spaces (:mod:`dgeo_graph.factors.attitude`); optionally with a Huber
  or Cauchy kernel.

Redundancy: 6n observations (3 INS and 3 photogrammetric angles per photo) and 3n
condition equations (the constraints) against 6n + 3 unknowns, r = 6n + 3n - (6n + 3) =
3n - 3; equivalently 6n observations against 3n + 3 unknowns once each camera attitude is
substituted by the chain. s0 = sqrt(chi^2 / r) with chi^2 the sum of the squared whitened
prior residuals.

The optimiser is a Levenberg-Marquardt loop driven from Python around GTSAM's
linearisation and sparse elimination (:func:`levenberg_marquardt`), never a GTSAM C++
optimiser with custom factors in it (DESIGN.md §4: a ``CustomFactor`` callback inside the
C++ optimisers costs time in proportion to the whole graph). After every step the camera
attitudes are put back onto the constraint (``image_from_object_i`` recomputed from the
chain), so that ``graph.error`` is the objective of the constrained problem and the LM's
accept/reject test is meaningful. It starts from the linear solution (paper eq. 5) and the
observed INS attitudes.

Outputs (one :class:`~dgeo_graph.results.CalibrationResult`, ``method="nonlinear"``,
``misalignment_model="exact"``): e, its covariance from GTSAM's marginal of the
misalignment variable (a-priori, i.e. with the stated sigmas; the s0-scaled one is in
``extra``), per-photo residuals in the paper's sign (photogrammetric angle - angle from the
INS and e), s0, iterations, convergence, and Baarda data snooping: normalised residuals
``w = (observation - adjusted) / sigma`` of each photo's three photogrammetric and three INS
angles, with the redundancy taken into account (:func:`data_snooping`); a photo with
``max |w| > blunder_threshold`` is reported, and removed with ``exclude_blunders``.

Frames and names: :mod:`dgeo_graph.rotations`; radians inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from dgeo_graph import factors
from dgeo_graph.estimate.problem import CalibrationProblem, calibrate_linear
from dgeo_graph.estimate.result import CalibrationResult
from dgeo_graph.errors import InputError
from dgeo_graph.geometry.rotations import SINGULAR_SIN, exp_so3, log_so3, orthonormality_error, roll_pitch_heading_from_nav_from_body
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.units import from_rad, to_rad

#: the paper's §6 sensor accuracies, used when neither options nor records give sigmas
DEFAULT_INS_SIGMA = tuple(float(v) for v in np.radians([0.005, 0.005, 0.025]))  # roll, pitch, heading
DEFAULT_PHOTO_SIGMA = tuple(float(v) for v in to_rad([0.003, 0.003, 0.011], "gon"))  # phi, omega, kappa
DEFAULT_INS_SIGMA_DEG = (0.005, 0.005, 0.025)
DEFAULT_PHOTO_SIGMA_GON = (0.003, 0.003, 0.011)

#: Baarda's critical value of |w| for a significance level alpha0 = 0.1 % (two-sided)
BAARDA_THRESHOLD = 3.29

#: default kernel thresholds k. GTSAM applies the kernel to the norm of a factor's whitened
#: 3-vector (one photo's or one INS epoch's three angles); an inlier's norm follows a chi
#: distribution with 3 degrees of freedom (mean 1.60, 95 % point 2.80). Huber: 2.80, so
#: that 95 % of good observations keep their full weight and a blunder's pull on e is
#: bounded at that of a 2.8-sigma residual. Cauchy: 2.80 as well (weight 1/2 at 2.8 sigma,
#: a 30-sigma blunder keeps < 1 % of its weight).
DEFAULT_ROBUST_THRESHOLD = {"huber": 2.8, "cauchy": 2.8}

#: LM convergence: largest step in units of each variable's prior sigma
LS_STEP_TOL = 1e-6
ROBUST_STEP_TOL = 1e-4

#: fewest photos a blunder exclusion may leave (r = 3n - 3 must stay > 0 with margin)
MIN_PHOTOS = 3


@dataclass(frozen=True)
class NonlinearOptions:
    """Settings of :func:`calibrate_nonlinear` (angles in radians).

    ``ins_sigma``: (roll, pitch, heading) standard deviations; overrides per-photo sigma
    columns; None -> per-photo ``problem.ins.sigma``, else the paper's defaults
    (0.005, 0.005, 0.025 deg). ``photo_sigma``: (phi, omega, kappa); overrides
    ``problem.photo.cov`` and ``problem.photo.sigma``; None -> the covariance, else the
    sigmas, else the paper's defaults (0.003, 0.003, 0.011 gon). ``robust``: None, "huber"
    or "cauchy"; ``robust_threshold``: its k in units of the whitened residual norm (None ->
    :data:`DEFAULT_ROBUST_THRESHOLD`). ``exclude_blunders``: re-adjust without the photos the
    data snooping flags (least squares: Baarda's iterative snooping, one at a time, worst
    first, on the linearised model, then a graph re-adjustment without them; robust: all
    flagged at once, the robust estimate was not distorted by them), until none is flagged.
    ``blunder_threshold``: critical |w| (default 3.29: Baarda, alpha0 = 0.1 %).
    ``max_iterations``: LM linearisations per adjustment.
    """

    ins_sigma: tuple | None = None
    photo_sigma: tuple | None = None
    robust: str | None = None
    robust_threshold: float | None = None
    exclude_blunders: bool = False
    blunder_threshold: float = BAARDA_THRESHOLD
    max_iterations: int = 100

    def __post_init__(self):
        for name in ("ins_sigma", "photo_sigma"):
            value = getattr(self, name)
            if value is not None:
                v = np.asarray(value, dtype=float)
                if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                    raise ValueError(f"{name} must be three positive standard deviations [rad], got {value!r}")
        if self.robust is not None and self.robust not in DEFAULT_ROBUST_THRESHOLD:
            raise ValueError(f"unknown robust kernel {self.robust!r}; expected one of {', '.join(DEFAULT_ROBUST_THRESHOLD)}")
        if self.robust_threshold is not None and not (self.robust_threshold > 0):
            raise ValueError(f"robust_threshold must be positive, got {self.robust_threshold!r}")
        if not (self.blunder_threshold > 0):
            raise ValueError(f"blunder_threshold must be positive, got {self.blunder_threshold!r}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"max_iterations must be at least 1, got {self.max_iterations!r}")

    @property
    def kernel_threshold(self) -> float | None:
        if self.robust is None:
            return None
        return float(self.robust_threshold) if self.robust_threshold is not None else DEFAULT_ROBUST_THRESHOLD[self.robust]


# --------------------------------------------------------------------------------------
# The stochastic model
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StochasticModel:
    """Angle covariances per photo: INS (roll, pitch, heading) and photo (phi, omega, kappa)."""

    ins_angle_cov: np.ndarray  # (N, 3, 3) rad^2
    photo_angle_cov: np.ndarray  # (N, 3, 3) rad^2
    ins_source: str
    photo_source: str

    def take(self, index) -> "StochasticModel":
        index = np.asarray(index, dtype=int)
        return StochasticModel(self.ins_angle_cov[index], self.photo_angle_cov[index], self.ins_source, self.photo_source)

    def describe(self) -> dict:
        """The sigmas used, with units and where they came from (for the result's ``extra``)."""

        def uniform(a):
            return bool(np.all(np.abs(a - a[0]) <= 1e-15 * np.abs(a[0]).max())) if len(a) else True

        ins_sd = np.sqrt(np.diagonal(self.ins_angle_cov, axis1=-2, axis2=-1))
        photo_sd = np.sqrt(np.diagonal(self.photo_angle_cov, axis1=-2, axis2=-1))
        out = {"ins_sigma_source": self.ins_source, "photo_sigma_source": self.photo_source}
        for name, sd, unit in (("ins_sigma", ins_sd, "deg"), ("photo_sigma", photo_sd, "gon")):
            values = from_rad(sd, unit)
            if uniform(sd):
                out[f"{name}_{unit}"] = values[0].tolist()
            else:  # per photo: the range (the values themselves are the user's input)
                out[f"{name}_{unit}"] = "per photo"
                out[f"{name}_{unit}_min"] = values.min(axis=0).tolist()
                out[f"{name}_{unit}_max"] = values.max(axis=0).tolist()
        diagonal = np.diagonal(self.photo_angle_cov, axis1=-2, axis2=-1)[..., None] * np.eye(3)
        if np.any(self.photo_angle_cov != diagonal):
            sd = np.sqrt(np.diagonal(self.photo_angle_cov, axis1=-2, axis2=-1))
            corr = self.photo_angle_cov / (sd[..., :, None] * sd[..., None, :])
            out["photo_cov"] = "per photo, with correlations"
            out["photo_corr_max_abs"] = float(np.max(np.abs(corr - np.eye(3))))
        return out


def _checked_sigma(sigma, n, what, ids):
    s = np.asarray(sigma, dtype=float)
    if s.shape != (n, 3):
        raise ValueError(f"{what} must have shape ({n}, 3), got {s.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(s) & (s > 0), axis=1))
    if bad.size:
        raise ValueError(f"{what}: missing or non-positive standard deviations for photo(s) {', '.join(str(ids[i]) for i in bad[:5])}")
    return s


def _singular_message(what: str, source: str, ids, indices, conv_name: str, names, angles, band_rad: float, limit: str, k: int) -> str:
    """``k``: index of the sequence's middle angle (the one at +-90 deg)."""
    i = int(indices[0])
    value = float(angles[i, k])
    more = f" (and {len(indices) - 1} more photo(s))" if len(indices) > 1 else ""
    return (
        f"{source}: photo id {ids[i]!r}{more}: {conv_name} {names[k]} = {from_rad(value, 'gon'):.4f} gon ({math.degrees(value):.4f} deg) "
        f"is at the convention's singularity (gimbal lock: within {from_rad(band_rad, 'gon'):.3f} gon of {limit}), where the "
        f"{what} standard deviations cannot be mapped to a rotation covariance; the nonlinear method cannot use this photo "
        f"(use --method linear, or remove the photo)"
    )


def check_not_singular(problem: CalibrationProblem) -> None:
    """Refuse photos whose photogrammetric or INS angles lie in their convention's singular
    band (the conventions' own extraction test: |sin(middle angle)| > SINGULAR_SIN, i.e.
    within about 0.009 gon of +-100 gon). There the Jacobian from the angles to the
    rotation's tangent (:mod:`dgeo_graph.factors.attitude`) is singular, so the angle
    sigmas give no rotation covariance (GTSAM: "Indeterminate linear system")."""
    band = math.acos(SINGULAR_SIN)
    conv = problem.convention
    a = problem.photo_angles
    try:
        conv.angles(conv.image_from_object(a[:, 0], a[:, 1], a[:, 2]))
    except SingularAttitudeError as exc:
        raise InputError(
            _singular_message(f"{'/'.join(conv.angle_names)}", problem.photo.source, problem.ids, exc.indices, conv.name.upper(), conv.angle_names, a, band, "+-100 gon", conv.middle_angle)
        ) from None
    try:
        roll_pitch_heading_from_nav_from_body(problem.nav_from_body)
    except SingularAttitudeError as exc:
        ins = problem.ins
        b = np.stack([ins.roll, ins.pitch, ins.heading], axis=-1)
        raise InputError(
            _singular_message("roll/pitch/heading", ins.source, problem.ids, exc.indices, "INS", ("roll", "pitch", "heading"), b, band, "+-100 gon", 1)
        ) from None


def default_photo_sigma(convention) -> np.ndarray:
    """The paper's photogrammetric sigmas in ``convention``'s angle order [rad]: 0.003 gon for
    the tilts, 0.011 gon for the turn about the viewing axis (kappa; yaw for yaw/pitch/roll)."""
    sd = np.full(3, DEFAULT_PHOTO_SIGMA[0])
    sd[getattr(convention, "view_axis_angle", 2)] = DEFAULT_PHOTO_SIGMA[2]
    return sd


def stochastic_model(problem: CalibrationProblem, options: NonlinearOptions) -> StochasticModel:
    """The angle covariances :func:`calibrate_nonlinear` uses (precedence in :class:`NonlinearOptions`)."""
    n = len(problem)
    if options.ins_sigma is not None:
        ins_sd, ins_source = np.tile(np.asarray(options.ins_sigma, float), (n, 1)), "options"
    elif problem.ins.sigma is not None:
        ins_sd, ins_source = _checked_sigma(problem.ins.sigma, n, "INS sigma columns", problem.ids), "records"
    else:
        ins_sd, ins_source = np.tile(np.asarray(DEFAULT_INS_SIGMA), (n, 1)), "default (paper §6)"
    if options.photo_sigma is not None:
        photo_cov, photo_source = factors.angle_covariance_from_sigma(np.tile(np.asarray(options.photo_sigma, float), (n, 1))), "options"
    elif problem.photo.cov is not None:
        photo_cov = np.asarray(problem.photo.cov, dtype=float)
        if photo_cov.shape != (n, 3, 3):
            raise ValueError(f"photo covariances must have shape ({n}, 3, 3), got {photo_cov.shape}")
        eig = np.linalg.eigvalsh(0.5 * (photo_cov + np.swapaxes(photo_cov, -1, -2)))
        bad = np.flatnonzero(~np.all(np.isfinite(eig) & (eig > 0), axis=1))
        if bad.size:
            raise ValueError(f"photo covariance not positive definite for photo(s) {', '.join(str(problem.ids[i]) for i in bad[:5])}")
        photo_source = "records (3x3 covariance per photo)"
    elif problem.photo.sigma is not None:
        photo_cov = factors.angle_covariance_from_sigma(_checked_sigma(problem.photo.sigma, n, "photo sigma columns", problem.ids))
        photo_source = "records"
    else:
        photo_cov = factors.angle_covariance_from_sigma(np.tile(default_photo_sigma(problem.convention), (n, 1)))
        photo_source = "default (paper §6)"
    return StochasticModel(factors.angle_covariance_from_sigma(ins_sd), photo_cov, ins_source, photo_source)


# --------------------------------------------------------------------------------------
# The graph
# --------------------------------------------------------------------------------------


def photo_key(i: int) -> int:
    """Key of photo i's camera attitude ``image_from_object``."""
    return gtsam.symbol("c", i)


def ins_key(i: int) -> int:
    """Key of photo i's INS attitude ``nav_from_body``."""
    return gtsam.symbol("n", i)


#: key of the misalignment ``camera_body_from_body`` = exp(-[e]x)
MISALIGNMENT_KEY = gtsam.symbol("m", 0)


@dataclass
class BoresightGraph:
    """The factor graph of one calibration and what its optimiser needs."""

    graph: gtsam.NonlinearFactorGraph
    photo_keys: list
    ins_keys: list
    ordering: gtsam.Ordering
    damping: list  # (key, (3,) sqrt of the diagonal of its prior information)
    photo_measured: np.ndarray  # (N, 3, 3) image_from_object from the photo angles
    ins_measured: np.ndarray  # (N, 3, 3) nav_from_body from the INS angles
    photo_tangent_cov: np.ndarray  # (N, 3, 3)
    ins_tangent_cov: np.ndarray  # (N, 3, 3)
    image_from_body: np.ndarray  # (3, 3)
    nav_from_object: np.ndarray  # (N, 3, 3)

    def initial_values(self, misalignment) -> gtsam.Values:
        """Observed INS attitudes, the misalignment e [rad], camera attitudes from the chain."""
        values = gtsam.Values()
        values.insert(MISALIGNMENT_KEY, gtsam.Rot3(exp_so3(-np.asarray(misalignment, float))))
        for k, n in zip(self.ins_keys, self.ins_measured):
            values.insert(k, gtsam.Rot3(n))
        for k, a in zip(self.photo_keys, self.chain(values)):
            values.insert(k, gtsam.Rot3(a))
        return values

    def chain(self, values) -> np.ndarray:
        """image_from_object_i = image_from_body @ R(e) @ nav_from_body_i^T @ nav_from_object_i."""
        n = rotations(values, self.ins_keys)
        r = values.atRot3(MISALIGNMENT_KEY).matrix()
        return (self.image_from_body @ r) @ np.swapaxes(n, -1, -2) @ self.nav_from_object

    def project(self, values) -> gtsam.Values:
        """Put the camera attitudes back onto the constraint (in place; returns ``values``)."""
        for k, a in zip(self.photo_keys, self.chain(values)):
            values.update(k, gtsam.Rot3(a))
        return values

    def chi2(self, values) -> tuple:
        """Squared whitened prior residuals, per photo: (photo (N,), INS (N,))."""

        def part(keys, measured, cov):
            x = rotations(values, keys)
            v = log_so3(np.swapaxes(measured, -1, -2) @ x)
            return np.einsum("ni,ni->n", v, np.linalg.solve(cov, v[..., None])[..., 0])

        return part(self.photo_keys, self.photo_measured, self.photo_tangent_cov), part(self.ins_keys, self.ins_measured, self.ins_tangent_cov)


def nearest_rotation(matrices) -> np.ndarray:
    """The rotations nearest (Frobenius) to (N, 3, 3) matrices: U V^T of their SVD.

    The ``grid-differential`` frame's C_n0^n' is the paper's first-order matrix, not a
    rotation (off by ~e_v^2/2, 1e-4 for an origin 1 deg off the central meridian); the
    exact-rotation model needs a rotation, and this is the one closest to it. Rotations
    pass unchanged (to round-off).
    """
    m = np.asarray(matrices, dtype=float)
    if np.max(orthonormality_error(m), initial=0.0) < 1e-13:
        return m
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def rotations(values, keys) -> np.ndarray:
    """The Rot3 values of ``keys`` as an (N, 3, 3) array."""
    return np.array([values.atRot3(k).matrix() for k in keys]).reshape(-1, 3, 3)


def build_graph(problem: CalibrationProblem, model: StochasticModel, robust: str | None = None, threshold: float | None = None) -> BoresightGraph:
    """The graph of :func:`calibrate_nonlinear` for ``problem`` under ``model``."""
    n = len(problem)
    conv = problem.convention
    ins = problem.ins
    ins_tangent = factors.tangent_covariance(factors.nav_from_body_tangent_from_angles(ins.roll, ins.pitch, ins.heading), model.ins_angle_cov)
    a = problem.photo_angles
    photo_tangent = factors.tangent_covariance(factors.image_from_object_tangent_from_angles(conv, a[:, 0], a[:, 1], a[:, 2]), model.photo_angle_cov)
    photo_measured = problem.image_from_object_photo
    ins_measured = problem.nav_from_body
    nav_from_object = np.ascontiguousarray(np.swapaxes(nearest_rotation(problem.object_from_nav), -1, -2))
    graph = gtsam.NonlinearFactorGraph()
    photo_keys = [photo_key(i) for i in range(n)]
    ins_keys = [ins_key(i) for i in range(n)]
    constraint = gtsam.noiseModel.Constrained.All(3)
    for i in range(n):
        graph.add(factors.boresight_factor(photo_keys[i], ins_keys[i], MISALIGNMENT_KEY, conv.image_from_body, nav_from_object[i], constraint))
        graph.add(factors.attitude_prior(photo_keys[i], photo_measured[i], photo_tangent[i], kernel=robust, threshold=threshold))
        graph.add(factors.attitude_prior(ins_keys[i], ins_measured[i], ins_tangent[i], kernel=robust, threshold=threshold))
    ordering = gtsam.Ordering()
    for pk, ik in zip(photo_keys, ins_keys):
        ordering.push_back(pk)
        ordering.push_back(ik)
    ordering.push_back(MISALIGNMENT_KEY)
    photo_info = np.linalg.inv(photo_tangent)
    ins_info = np.linalg.inv(ins_tangent)
    damping = [(k, np.sqrt(np.diagonal(p))) for k, p in zip(photo_keys, photo_info)]
    damping += [(k, np.sqrt(np.diagonal(p))) for k, p in zip(ins_keys, ins_info)]
    damping.append((MISALIGNMENT_KEY, np.sqrt(np.diagonal(photo_info.sum(axis=0)))))
    return BoresightGraph(
        graph=graph,
        photo_keys=photo_keys,
        ins_keys=ins_keys,
        ordering=ordering,
        damping=damping,
        photo_measured=photo_measured,
        ins_measured=ins_measured,
        photo_tangent_cov=photo_tangent,
        ins_tangent_cov=ins_tangent,
        image_from_body=np.asarray(conv.image_from_body, float),
        nav_from_object=nav_from_object,
    )


# --------------------------------------------------------------------------------------
# The optimiser
# --------------------------------------------------------------------------------------


def whitened_step(delta, scale) -> float:
    """Largest |component| of a ``gtsam.VectorValues`` step times ``scale`` (in key order)."""
    v = delta.vector()
    if v.size == 0:
        return 0.0
    if scale.size != v.size:
        return float(np.max(np.abs(v)))
    return float(np.max(np.abs(v * scale)))


@dataclass(frozen=True)
class LMReport:
    """Outcome of :func:`levenberg_marquardt`."""

    values: gtsam.Values
    iterations: int  # linearisations
    converged: bool
    error: float  # graph.error at ``values``
    initial_error: float
    lambda_final: float
    message: str


def levenberg_marquardt(
    graph,
    values,
    ordering,
    damping,
    *,
    project=None,
    max_iterations: int = 100,
    lambda_initial: float = 1e-5,
    lambda_factor: float = 10.0,
    lambda_max: float = 1e8,
    step_tol: float = 1e-6,
    relative_tol: float = 1e-12,
) -> LMReport:
    """Levenberg-Marquardt driven from Python around GTSAM's linearisation and elimination.

    Each iteration linearises ``graph`` at ``values`` (a Python-owned ``gtsam.Values``: the
    custom factors' callbacks cost O(1) each, DESIGN.md §4), adds Marquardt damping
    ``lambda * diag(D_k)`` for every variable k (``damping``: (key, sqrt(D_k)) pairs, D_k the
    diagonal of the variable's prior information, so that lambda is relative), solves with
    GTSAM's sparse multifrontal elimination in ``ordering``, retracts, applies ``project``
    (if given) and accepts the step if ``graph.error`` does not increase (lambda / 10), else
    retries with lambda * 10. The step is measured whitened, each variable's components
    times sqrt(D_k) (in units of its prior sigma). Converged when an accepted step's
    largest whitened component is below ``step_tol`` or the error decreased by less than
    ``relative_tol`` of itself, or when no step can decrease the error any more and the
    step is below ``step_tol``.
    """
    err0 = err = graph.error(values)
    lam = lambda_initial
    damping = sorted(((int(key), np.asarray(d, float)) for key, d in damping), key=lambda kd: kd[0])
    # VectorValues.vector() concatenates in key order: the whitening scale in that order
    scale = np.concatenate([d for _, d in damping]) if damping else np.zeros(0)
    damping = [(key, np.diag(d)) for key, d in damping]
    unit = gtsam.noiseModel.Unit.Create(3)
    zero = np.zeros(3)
    converged = False
    message = "maximum number of iterations reached"
    iterations = 0
    while iterations < max_iterations:
        linear = graph.linearize(values)
        iterations += 1
        accepted = False
        while True:
            damped = gtsam.GaussianFactorGraph()
            damped.push_back(linear)
            root = math.sqrt(lam)
            for key, d in damping:
                damped.add(key, root * d, zero, unit)
            delta = damped.optimize(ordering)
            step = whitened_step(delta, scale)
            candidate = values.retract(delta)
            if project is not None:
                candidate = project(candidate)
            new_err = graph.error(candidate)
            if new_err <= err:
                accepted = True
                break
            if step <= step_tol:
                break
            if lam >= lambda_max:
                break
            lam *= lambda_factor
        if not accepted:
            converged = step <= step_tol
            message = "no further decrease (at the minimum to round-off)" if converged else "no decrease with maximum damping"
            break
        decrease = err - new_err
        values, err = candidate, new_err
        lam = max(lam / lambda_factor, 1e-12)
        if step <= step_tol or decrease <= relative_tol * err:
            converged = True
            message = "step below tolerance" if step <= step_tol else "relative decrease below tolerance"
            break
    return LMReport(values, iterations, converged, float(err), float(err0), float(lam), message)


# --------------------------------------------------------------------------------------
# Data snooping (Baarda)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Snooping:
    """Normalised residuals and redundancy numbers of every observation (angles, per photo).

    ``w_photo`` (N, 3) phi, omega, kappa; ``w_ins`` (N, 3) roll, pitch, heading:
    w = (observation - adjusted value) / its standard deviation, in the P-weighted form
    that holds for correlated observations. ``redundancy_photo``/``redundancy_ins`` (N, 3):
    redundancy numbers (diagonal of Q_vv P), summing to 3n - 3. ``cofactor`` (3, 3): the
    a-priori covariance of e [rad^2] of the reduced model (equals the graph's marginal to
    first order).
    """

    w_photo: np.ndarray
    w_ins: np.ndarray
    redundancy_photo: np.ndarray
    redundancy_ins: np.ndarray
    cofactor: np.ndarray
    misclosure: np.ndarray  # (N, 3) photo - computed angles [rad]
    chi2: float  # sum of d^T M^-1 d

    @property
    def w_max(self) -> np.ndarray:
        """Largest |w| of each photo's six observations, (N,)."""
        return np.maximum(np.max(np.abs(self.w_photo), axis=1), np.max(np.abs(self.w_ins), axis=1))


def angle_jacobians(problem: CalibrationProblem, misalignment):
    """Jacobians of the photo angles computed from the INS, f(INS angles, e) (exact model).

    Returns (G, H), each (N, 3, 3): G = d f / d (roll, pitch, heading), H = d f / d e, at
    the observed INS angles and ``misalignment`` [rad]. Derivation: with D_i =
    body_from_object_i and the right perturbations of :mod:`dgeo_graph.factors`,
    xi_image = -D^T xi_nav and, for R(e) = exp(-[e]x), xi_image = -D^T J_r(-e) de.
    """
    e = np.asarray(misalignment, float)
    d = problem.body_from_object
    f = problem.computed_angles(e, "exact")
    j_photo = factors.image_from_object_tangent_from_angles(problem.convention, f[:, 0], f[:, 1], f[:, 2])
    j_ins = factors.nav_from_body_tangent_from_angles(problem.ins.roll, problem.ins.pitch, problem.ins.heading)
    dt = np.swapaxes(d, -1, -2)
    g = -np.linalg.solve(j_photo, dt @ j_ins)
    h = -np.linalg.solve(j_photo, dt @ factors.right_jacobian(-e))
    return g, h


@dataclass(frozen=True)
class _SnoopTerms:
    """Per-photo pieces of the reduced model at one linearisation point."""

    d: np.ndarray  # (N, 3) misclosure a - f(b, e)
    g: np.ndarray  # (N, 3, 3) d f / d b
    h: np.ndarray  # (N, 3, 3) d f / d e
    m_inv: np.ndarray  # (N, 3, 3) (Q_a + G Q_b G^T)^-1
    q_a: np.ndarray
    q_b: np.ndarray


def _snoop_terms(problem: CalibrationProblem, misalignment, model: StochasticModel) -> _SnoopTerms:
    g, h = angle_jacobians(problem, misalignment)
    d = problem.residuals(misalignment, "exact")
    q_a, q_b = model.photo_angle_cov, model.ins_angle_cov
    m_inv = np.linalg.inv(q_a + g @ q_b @ np.swapaxes(g, -1, -2))
    return _SnoopTerms(d, g, h, m_inv, q_a, q_b)


def _snoop(t: _SnoopTerms, index, reestimate: bool = False) -> Snooping:
    """Snooping of the photos ``index`` at the linearisation point's e, or (``reestimate``)
    with e re-estimated by least squares from these photos alone, to first order."""
    d, g, h, m_inv, q_a, q_b = (a[index] for a in (t.d, t.g, t.h, t.m_inv, t.q_a, t.q_b))
    ht = np.swapaxes(h, -1, -2)
    gt = np.swapaxes(g, -1, -2)
    mh = m_inv @ h
    q_ee = np.linalg.inv(np.einsum("nij,njk->ik", ht, mh))
    if reestimate:  # the Gauss-Newton update of e for this photo set
        r = d - np.einsum("nij,j->ni", h, q_ee @ np.einsum("nji,nj->i", mh, d))
    else:
        r = d
    k = np.einsum("nij,nj->ni", m_inv, r)
    q_kk = m_inv - mh @ q_ee @ np.swapaxes(mh, -1, -2)
    gk = -np.einsum("nij,nj->ni", gt, k)
    q_gg = gt @ q_kk @ g
    var_k = np.diagonal(q_kk, axis1=-2, axis2=-1)
    var_g = np.diagonal(q_gg, axis1=-2, axis2=-1)
    # an observation without redundancy (its residual's variance vanishes against its
    # total) cannot be tested: w is undefined there (NaN), e.g. with a single photo
    testable_k = var_k > 1e-9 * np.diagonal(m_inv, axis1=-2, axis2=-1)
    testable_g = var_g > 1e-9 * np.diagonal(gt @ m_inv @ g, axis1=-2, axis2=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w_photo = np.where(testable_k, k / np.sqrt(np.abs(var_k)), np.nan)
        w_ins = np.where(testable_g, gk / np.sqrt(np.abs(var_g)), np.nan)
    r_photo = np.diagonal(q_a @ q_kk, axis1=-2, axis2=-1)
    r_ins = np.diagonal(q_b @ q_gg, axis1=-2, axis2=-1)
    chi2 = float(np.einsum("ni,ni->", r, k)) if len(r) else 0.0
    return Snooping(w_photo, w_ins, r_photo, r_ins, q_ee, r, chi2)


def data_snooping(problem: CalibrationProblem, misalignment, model: StochasticModel) -> Snooping:
    """Baarda's normalised residuals at the estimate ``misalignment`` [rad] (vectorised).

    Per photo the condition a - f(b, e) = 0 links the photo angles a (covariance Q_a) and
    the INS angles b (Q_b); with the misclosure d = a - f(b, e), G and H of
    :func:`angle_jacobians`, M = Q_a + G Q_b G^T, Q_ee = (sum H^T M^-1 H)^-1, k = M^-1 d and
    Q_kk = M^-1 - M^-1 H Q_ee H^T M^-1 (Gauss-Helmert model), the observations'
    P-weighted residuals are k (photo) and -G^T k (INS) with cofactors Q_kk and
    G^T Q_kk G, so w = k_j / sqrt(Q_kk,jj) and w = -(G^T k)_j / sqrt((G^T Q_kk G)_jj).
    The residuals are those at ``misalignment`` (for a robust estimate too, whose blunders
    then stand out); the cofactors are those of least squares.
    """
    return _snoop(_snoop_terms(problem, misalignment, model), np.arange(len(problem)))


def iterative_data_snooping(problem: CalibrationProblem, misalignment, model: StochasticModel, threshold: float = BAARDA_THRESHOLD, min_photos: int = 3) -> list:
    """Baarda's iterative data snooping on the model linearised at ``misalignment``.

    Removes the photo with the largest max |w| above ``threshold``, re-estimates e and the
    normalised residuals of the rest (first order, numpy: no graph solve), and repeats
    until no photo exceeds it or ``min_photos`` remain. Returns the removed photos'
    indices, worst first.
    """
    terms = _snoop_terms(problem, misalignment, model)
    keep = np.arange(len(problem))
    removed = []
    while len(keep) > min_photos:
        w_max = np.nan_to_num(_snoop(terms, keep, reestimate=True).w_max, nan=0.0)
        j = int(np.argmax(w_max))
        if w_max[j] <= threshold:
            break
        removed.append(int(keep[j]))
        keep = np.delete(keep, j)
    return removed


def _gamma_p(a: float, x: float) -> float:
    """Regularised lower incomplete gamma P(a, x): series below a + 1, Lentz's continued
    fraction above (Numerical Recipes §6.2); written here to keep scipy out of the library."""
    if x <= 0.0:
        return 0.0
    log_front = -x + a * math.log(x) - math.lgamma(a)
    if x < a + 1.0:
        term = total = 1.0 / a
        ap = a
        for _ in range(10000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return total * math.exp(log_front)
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        step = d * c
        h *= step
        if abs(step - 1.0) < 1e-16:
            break
    return 1.0 - h * math.exp(log_front)


def chi2_quantile(p: float, dof: int) -> float:
    """Quantile of the chi-square distribution with ``dof`` degrees of freedom (bisection
    on its cdf P(dof/2, x/2); tested against scipy)."""
    lo, hi = 0.0, dof + 20.0 * math.sqrt(2.0 * dof) + 50.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _gamma_p(0.5 * dof, 0.5 * mid) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def global_test(chi2: float, redundancy: int, alpha: float = 0.05) -> dict | None:
    """The global (chi-square) test of the stochastic model: is s0^2 = chi2 / r consistent
    with 1? Two-sided at ``alpha``; None without redundancy."""
    if redundancy < 1:
        return None
    lo = chi2_quantile(alpha / 2.0, redundancy) / redundancy
    hi = chi2_quantile(1.0 - alpha / 2.0, redundancy) / redundancy
    s0_squared = chi2 / redundancy
    verdict = "consistent" if lo <= s0_squared <= hi else ("sigmas too large" if s0_squared < lo else "sigmas too small (or blunders)")
    return {"s0_squared": s0_squared, "alpha": alpha, "interval": [lo, hi], "passed": lo <= s0_squared <= hi, "verdict": verdict}


# --------------------------------------------------------------------------------------
# The calibration
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Adjustment:
    misalignment: np.ndarray
    covariance: np.ndarray
    chi2: float
    lm: LMReport


def _first_line(exc: BaseException) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def _adjust(problem: CalibrationProblem, model: StochasticModel, initial, options: NonlinearOptions) -> _Adjustment:
    # GTSAM reports an unsolvable graph (indeterminate or ill-posed linear system) as a
    # RuntimeError with a many-line explanation: one line for the user instead
    try:
        return _adjust_graph(problem, model, initial, options)
    except RuntimeError as exc:
        raise InputError(
            f"{problem.photo.source}: the nonlinear calibration graph of {len(problem)} photo(s) could not be solved "
            f"(GTSAM: {_first_line(exc)}); check the photos' angles, sigmas and the convention, or use --method linear"
        ) from None


def _adjust_graph(problem: CalibrationProblem, model: StochasticModel, initial, options: NonlinearOptions) -> _Adjustment:
    bg = build_graph(problem, model, options.robust, options.kernel_threshold)
    # least squares converges quadratically: stop at 1e-6 sigma; a robust kernel's IRLS
    # converges linearly, and 1e-4 sigma is far below any precision that matters
    lm = levenberg_marquardt(
        bg.graph,
        bg.initial_values(initial),
        bg.ordering,
        bg.damping,
        project=bg.project,
        max_iterations=int(options.max_iterations),
        step_tol=LS_STEP_TOL if options.robust is None else ROBUST_STEP_TOL,
    )
    r = lm.values.atRot3(MISALIGNMENT_KEY).matrix()
    e = -log_so3(r)
    # marginal of the misalignment variable's tangent xi (R(e) exp(xi)); e = -log(R) gives
    # de = -J_r(-e)^-1 xi
    cov_xi = gtsam.Marginals(bg.graph, lm.values).marginalCovariance(MISALIGNMENT_KEY)
    jac = factors.right_jacobian_inverse(-e)
    cov_e = jac @ cov_xi @ jac.T
    chi2_photo, chi2_ins = bg.chi2(lm.values)
    return _Adjustment(e, 0.5 * (cov_e + cov_e.T), float(np.sum(chi2_photo) + np.sum(chi2_ins)), lm)


def calibrate_nonlinear(problem: CalibrationProblem, options: NonlinearOptions = NonlinearOptions()) -> CalibrationResult:
    """The rigorous misalignment calibration (module docstring); model ``exact``.

    Initialised from :func:`~dgeo_graph.calibration.calibrate_linear`. Returns a
    :class:`~dgeo_graph.results.CalibrationResult` whose ``extra`` holds the sigmas used
    (with units and source), the robust settings, the redundancy, chi^2, the s0-scaled
    covariance, the normalised residuals and redundancy numbers of every photo, the
    excluded photos (with their residuals) and the LM's messages.
    """
    n_all = len(problem)
    if n_all < 1:
        raise ValueError("the nonlinear calibration needs at least one photo")
    check_not_singular(problem)
    model_all = stochastic_model(problem, options)
    initial = calibrate_linear(problem).misalignment
    active = np.arange(n_all)
    excluded: list = []
    iterations_total = 0
    rounds = 0
    while True:
        sub = problem if len(active) == n_all else problem.subset(active)
        model = model_all if len(active) == n_all else model_all.take(active)
        adj = _adjust(sub, model, initial, options)
        iterations_total += adj.lm.iterations
        rounds += 1
        snoop = data_snooping(sub, adj.misalignment, model)
        w_max = snoop.w_max
        flagged = np.flatnonzero(np.nan_to_num(w_max, nan=0.0) > options.blunder_threshold)
        if not options.exclude_blunders or flagged.size == 0:
            break
        if options.robust is None:
            # least squares: one at a time, worst first, on the linearised model; then the
            # graph re-adjusts without them all and the test is repeated
            remove = np.array(iterative_data_snooping(sub, adj.misalignment, model, options.blunder_threshold, MIN_PHOTOS), dtype=int)
        else:
            # the robust estimate was not distorted by the blunders: all flagged at once
            remove = flagged[: max(len(active) - MIN_PHOTOS, 0)]
        if remove.size == 0:
            break
        excluded.extend(int(active[i]) for i in remove)
        active = np.delete(active, remove)
        initial = adj.misalignment
    n = len(active)
    redundancy = 3 * n - 3
    s0 = math.sqrt(adj.chi2 / redundancy) if redundancy > 0 else float("nan")
    excluded_ids = tuple(problem.ids[i] for i in excluded)
    still_flagged = tuple(sub.ids[i] for i in flagged)
    blunders = excluded_ids + still_flagged
    residuals = sub.residuals(adj.misalignment, "exact")
    extra = {
        "redundancy": redundancy,
        "chi2": adj.chi2,
        "global_test": global_test(adj.chi2, redundancy),
        "misalignment_cov_scaled_deg2": np.degrees(np.degrees(adj.covariance * (s0 * s0 if redundancy > 0 else np.nan))),
        "misalignment_std_scaled_deg": np.degrees(np.sqrt(np.diag(adj.covariance)) * s0) if redundancy > 0 else [None] * 3,
        "covariance": "a priori (stated sigmas), from GTSAM's marginal of the misalignment variable; the *_scaled_* keys multiply it by s0^2",
        "sigmas": model_all.describe(),
        "robust": None if options.robust is None else {"kernel": options.robust, "threshold": options.kernel_threshold, "applied_to": "norm of each prior's whitened 3-vector"},
        "blunder_threshold": float(options.blunder_threshold),
        "normalised_residuals": [
            {"id": pid, "w_photo": wp, "w_ins": wi, "redundancy_photo": rp, "redundancy_ins": ri}
            for pid, wp, wi, rp, ri in zip(sub.ids, snoop.w_photo, snoop.w_ins, snoop.redundancy_photo, snoop.redundancy_ins)
        ],
        "excluded": list(excluded_ids),
        "rounds": rounds,
        "iterations_total": iterations_total,
        "optimizer": {"name": "Levenberg-Marquardt (Python-driven, GTSAM elimination)", "message": adj.lm.message, "initial_error": adj.lm.initial_error, "final_error": adj.lm.error},
    }
    frame_error = float(np.max(orthonormality_error(problem.object_from_nav), initial=0.0))
    if frame_error > 1e-13:
        extra["object_from_nav_orthonormalised"] = {
            "max_orthonormality_error": frame_error,
            "note": f"the {problem.settings.get('frame', 'object')} frame's object_from_nav is not a rotation (first-order C_n0^n'); the nearest rotation was used",
        }
    if excluded:
        ex = problem.subset(excluded)
        extra["excluded_residual_gon"] = [{"id": pid, "residual_gon": from_rad(r, "gon")} for pid, r in zip(ex.ids, ex.residuals(adj.misalignment, "exact"))]
    return CalibrationResult(
        method="nonlinear",
        misalignment_model="exact",
        misalignment=adj.misalignment,
        misalignment_cov=adj.covariance,
        s0=s0,
        photo_ids=sub.ids,
        residuals=residuals,
        settings=dict(problem.settings),
        iterations=adj.lm.iterations,
        converged=bool(adj.lm.converged),
        blunders=blunders,
        extra=extra,
    )
