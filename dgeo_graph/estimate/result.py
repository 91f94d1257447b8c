"""The one result object every calibration estimator returns.

Angles are radians inside (degrees and gon only in the writers,
:mod:`dgeo_graph.io.results`). Residuals follow the paper's Table 5 sign: delta =
photogrammetric angle - angle computed from the INS with the adjusted misalignment,
wrapped to (-200, 200] gon, in the convention's angle order (phi, omega, kappa; or yaw,
pitch, roll).

Warnings (:func:`calibration_warnings`) are collected here as plain sentences on the result
(``warnings``): the writers put them into RESULT.json/COMPARE.json and the command prints
them on stderr; nothing here prints.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dgeo_graph.estimate.statistics import GlobalTest, Snooping, SnoopingLevel
from dgeo_graph.units import from_rad

if TYPE_CHECKING:  # (an annotation only: importing it imports GTSAM, which the warnings here, and dgeo convert, do without)
    from dgeo_graph.estimate.stochastic import StochasticModel


def residual_std(residuals) -> np.ndarray:
    """Per-angle standard deviation sqrt(sum delta^2 / (n - 1)) of (N, 3) residuals.

    Each angle type carries one of the three unknowns, so its residuals lose one degree of
    freedom (n - 1); this is how the paper's 'Std.dev. (phi, omega, kappa)' row is read here.
    """
    r = np.asarray(residuals, dtype=float)
    n = r.shape[0]
    if n < 2:
        return np.full(3, np.nan)
    return np.sqrt(np.sum(r * r, axis=0) / (n - 1))


@dataclass(frozen=True)
class NonlinearDiagnostics:
    """What the angle-level nonlinear calibration reports besides its estimate (radians).

    * ``chi2``: sum of the squared whitened prior residuals at the estimate;
      ``global_test``: its chi-square test (None without redundancy);
    * ``misalignment_cov_scaled`` (3, 3) [rad^2]: the a-priori covariance times s0^2 (NaN
      without redundancy);
    * ``stochastic``: the sigmas used, for all photos given (with their sources);
    * ``robust``, ``robust_threshold``: the kernel and its k (None for least squares);
      ``blunder_threshold``: the critical |w|; ``snooping_level``: the level it comes from
      (tests m, alpha per test, the false alarms m * alpha expected on this block);
    * ``snooping``: normalised residuals and redundancy numbers of the adjusted photos (the
      result's ``photo_ids`` order; ``w_a``/``redundancy_a`` photo angles, ``w_b``/
      ``redundancy_b`` INS roll, pitch, heading);
    * ``excluded``: ids removed by ``exclude_blunders``, in the order removed;
      ``excluded_residuals`` (K, 3) [rad]: their residuals against the final estimate;
    * ``rounds``: adjustments run; ``iterations_total``: LM linearisations over all rounds;
    * ``optimizer_name``, ``optimizer_message``, ``optimizer_initial_error``,
      ``optimizer_final_error``: the last LM run's solver, stop reason and graph errors;
    * ``frame_orthonormality_error``: how far the object frame's object_from_nav was from a
      rotation (``grid-differential``: the nearest rotation was used).
    """

    chi2: float
    global_test: GlobalTest | None
    misalignment_cov_scaled: np.ndarray
    stochastic: StochasticModel
    robust: str | None
    robust_threshold: float | None
    blunder_threshold: float
    snooping: Snooping
    excluded: tuple
    excluded_residuals: np.ndarray
    rounds: int
    iterations_total: int
    optimizer_name: str
    optimizer_message: str
    optimizer_initial_error: float
    optimizer_final_error: float
    frame_orthonormality_error: float = 0.0
    snooping_level: SnoopingLevel | None = None

    @property
    def misalignment_std_scaled(self) -> np.ndarray:
        """(3,) [rad]: s0-scaled standard deviations of e (NaN without redundancy)."""
        return np.sqrt(np.diag(self.misalignment_cov_scaled))


@dataclass(frozen=True)
class CalibrationResult:
    """Estimate, covariance, residuals, statistics and provenance of one calibration.

    ``redundancy``: the adjustment's degrees of freedom (3n - 3 for both the linear and the
    angle-level estimators); ``diagnostics``: the nonlinear estimator's
    (:class:`NonlinearDiagnostics`), None for the linear one.
    """

    method: str
    misalignment_model: str
    misalignment: np.ndarray  # (3,) rad, (e_x, e_y, e_z)
    misalignment_cov: np.ndarray  # (3, 3) rad^2
    s0: float
    photo_ids: tuple
    residuals: np.ndarray  # (N, 3) rad, (dphi, domega, dkappa), paper sign
    settings: dict = field(default_factory=dict)  # system, frame, origin, units, sigmas ...
    iterations: int | None = None
    converged: bool | None = None
    blunders: tuple = ()
    redundancy: int | None = None
    diagnostics: NonlinearDiagnostics | None = None
    warnings: tuple = ()  # sentences (:func:`calibration_warnings`)

    @property
    def misalignment_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.misalignment_cov))

    @property
    def misalignment_corr(self) -> np.ndarray:
        s = self.misalignment_std
        return self.misalignment_cov / np.outer(s, s)

    @property
    def residual_std(self) -> np.ndarray:
        return residual_std(self.residuals)


# --------------------------------------------------------------------------------------
# Warnings: what a user must look at although the run succeeded
# --------------------------------------------------------------------------------------

#: beyond these a calibration is almost surely a convention, frame or unit mix-up (the
#: paper's system reached 0.003/0.011 gon; boresights are mounted to within a few degrees)
IMPLAUSIBLE_RESIDUAL_GON = 0.5
IMPLAUSIBLE_MISALIGNMENT_DEG = 10.0
#: a lever arm (INS reference point -> projection centre) beyond this is no survey system's
#: (the largest aircraft installations are a few metres): a unit or sign mix-up, or no solution
IMPLAUSIBLE_LEVER_ARM_M = 50.0

#: |cos| of a sequence's middle angle below this: within 5.7 deg of its singularity
#: (DJI gimbal pitch -90 deg = nadir), where errors of the two outer angles are amplified
#: more than 10-fold (1/|cos|) and the two become one turn
NEAR_SINGULAR_COS = 0.1


def implausible_warning(result) -> str | None:
    """The residuals or the misalignment are beyond any INS/bundle accuracy (None if not)."""
    r = from_rad(result.residual_std, "gon")
    worst = float(np.nanmax(r)) if np.any(np.isfinite(r)) else float("nan")
    size = float(np.degrees(np.linalg.norm(result.misalignment)))
    if not (worst > IMPLAUSIBLE_RESIDUAL_GON or size > IMPLAUSIBLE_MISALIGNMENT_DEG):
        return None
    return (
        f"residual std up to {worst:.3g} gon and |e| = {size:.3g} deg are far beyond any INS/bundle "
        f"accuracy or mounting tolerance: check setting 'system', setting 'frame' and the angle units (`dgeo detect` tries them all)"
    )


def _ids(ids, limit: int = 10) -> str:
    ids = [str(i) for i in ids]
    return ", ".join(ids[:limit]) + (f" and {len(ids) - limit} more" if len(ids) > limit else "")


def near_singular_rows(convention, angles) -> np.ndarray:
    """Indices of the rows of ``angles`` (N, 3) [rad] whose middle angle lies within 5.7 deg
    of +-90 deg (:data:`NEAR_SINGULAR_COS`)."""
    middle = np.asarray(angles, dtype=float).reshape(-1, 3)[:, convention.middle_angle]
    return np.flatnonzero(np.abs(np.cos(middle)) < NEAR_SINGULAR_COS)


def near_singular_warning(convention, angles, ids, source: str) -> str | None:
    """Photos whose angles (N, 3) [rad] of ``convention`` lie near its singularity (the
    middle angle within 5.7 deg of +-90 deg; :data:`NEAR_SINGULAR_COS`), or None."""
    near = near_singular_rows(convention, angles)
    if near.size == 0:
        return None
    names = convention.angle_names
    outer = [a for i, a in enumerate(names) if i != convention.middle_angle]
    where = " (nadir)" if convention.name == "dji-gimbal" else ""
    return (
        f"{source}: {near.size} photo(s) with {convention.name} {names[convention.middle_angle]} within "
        f"{np.degrees(np.arcsin(NEAR_SINGULAR_COS)):.1f} deg of +-90 deg{where}, "
        f"the sequence's singularity: {outer[0]} and {outer[1]} there are nearly one turn, their errors amplified "
        f"more than {1 / NEAR_SINGULAR_COS:.0f}-fold (photo id(s) {_ids(np.asarray(ids, dtype=object)[near])})"
    )


def blunder_warning(result) -> str | None:
    """The photos data snooping flagged or excluded, with the false alarms the test level
    expects on this block (None if none was flagged)."""
    d = result.diagnostics
    if d is None or not result.blunders:
        return None
    excluded = set(d.excluded)
    kept = [b for b in result.blunders if b not in excluded]
    parts = []
    if d.excluded:
        parts.append(f"{len(d.excluded)} excluded ({_ids(d.excluded)})")
    if kept:
        parts.append(f"{len(kept)} flagged and kept ({_ids(kept)})")
    text = f"data snooping (max |w| > {d.blunder_threshold:.3g}{_level_text(d.snooping_level)}): {'; '.join(parts)}"
    level = d.snooping_level
    if level is not None and level.level == "per-test" and level.expected_false_alarms >= 1:
        text += "; setting 'snooping_level' = block tests at 0.1 % for the whole block"
    return text


def _level_text(level) -> str:
    if level is None:
        return ""
    return f", {level.level} level, {level.expected_false_alarms:.2g} false alarm(s) expected on {level.tests} tests"


def ignored_sigma_warning(result, problem) -> str | None:
    """Per-photo sigma (or covariance) columns that the unweighted linear method does not use."""
    if result.method != "linear":
        return None
    files = []
    if getattr(problem.ins, "sigma", None) is not None:
        files.append(f"{problem.ins.source} (roll/pitch/heading sigmas)")
    if getattr(problem.photo, "sigma", None) is not None or getattr(problem.photo, "cov", None) is not None:
        files.append(f"{problem.photo.source} ({'/'.join(problem.convention.angle_names)} sigmas)")
    if not files:
        return None
    return (
        f"per-photo standard deviations in {' and '.join(files)} are not used: the linear method (paper eq. 5) "
        f"is unweighted; setting 'method' = nonlinear weights the photos by them"
    )


def with_warnings(result: CalibrationResult, problem) -> CalibrationResult:
    """``result`` with :func:`calibration_warnings` added to its ``warnings`` (each once)."""
    found = tuple(dict.fromkeys(result.warnings + calibration_warnings(result, problem)))
    return result if found == result.warnings else dataclasses.replace(result, warnings=found)


def calibration_warnings(result, problem) -> tuple:
    """The warnings of a calibration ``result`` of ``problem``: those of its inputs
    (``problem.warnings``: photos without an INS record, the direction of travel against
    the heading), implausible residuals or misalignment, photos flagged by data snooping,
    per-photo sigmas the linear method ignores, photo angles near their convention's
    singularity. A tuple of sentences."""
    found = (
        *getattr(problem, "warnings", ()),
        implausible_warning(result),
        blunder_warning(result),
        ignored_sigma_warning(result, problem),
        near_singular_warning(problem.convention, problem.photo_angles, problem.ids, problem.photo.source),
    )
    return tuple(w for w in found if w)
