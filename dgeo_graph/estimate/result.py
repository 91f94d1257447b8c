"""The one result object every calibration estimator returns.

Angles are radians inside (degrees and gon only in the writers,
:mod:`dgeo_graph.io.results`). Residuals follow the paper's Table 5 sign: delta =
photogrammetric angle - angle computed from the INS with the adjusted misalignment,
wrapped to (-200, 200] gon, in the convention's angle order (phi, omega, kappa; or yaw,
pitch, roll).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from dgeo_graph.estimate.statistics import GlobalTest, Snooping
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
      ``blunder_threshold``: the critical |w|;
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
