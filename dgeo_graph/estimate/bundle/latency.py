"""The time offset Δt [s] between the exposure times and the GNSS/INS time as a parameter of
the integrated bundle (issue 20; Kalibr's and MicMac's time offset).

A photo stamped t_i was exposed at t_i + Δt: its body pose (the bundle's variable) is the
trajectory's at t_i + Δt, while its GNSS/INS observation is the trajectory's at t_i. To first
order in Δt, with the trajectory's velocity v_i (object frame [m/s]) and angular rate ω_i at
the exposure (the left tangent of body_from_object per second, i.e. minus the body-frame
angular rate: R(t + Δt) = Exp(ω_i·Δt)·R(t)):

    GNSS:  X_gnss,i = X_ref,i − v_i·Δt          INS:  R₀,i = Exp(−ω_i·Δt)·R_i

so the GNSS rows gain the column −v_i (:func:`position_design`) and the attitude rows
r = L·Log(R·R₀ᵀ·Exp(−ω_iΔt)) (:class:`LatencyAttitudePrior`). Δt is one global entry after the
calibration's free globals and a GNSS bias's (start 0). In a camera rig (:mod:`.rig`) the rows
are the exposures' (one body pose and record each): v_i and ω_i are the exposure's, the same for
its photos (:func:`.gnss_bias.check_exposures`).

**Separability.** For a straight strip at constant speed, v_i·Δt is a fixed along-track
offset in the body frame: the lever arm's x takes it exactly. Only speed changes (or turns
with a rate, through the attitude rows) separate Δt from an estimated lever arm;
:func:`check_separable` refuses a block that has neither, saying so. With GNSS shifts per strip
(:mod:`.gnss_bias`) the mean v̄_k·Δt of a strip is that strip's shift: the position rows keep only
the speed's changes within a strip, and the attitude rows (ω_i·Δt, some 0.015° at 5°/s and 3 ms
against an INS's 0.003°) carry most of Δt; a correlation of Δt with a shift beyond 0.9 is a
warning (:func:`.gnss_bias.correlation_warnings`). ``datasets/aerial_gnss`` is such a flight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError

from . import so3
from .models import left_jacobian_inverse
from .priors import AttitudePrior

__all__ = [
    "Latency",
    "LatencyAttitudePrior",
    "position_design",
    "check_separable",
    "lever_arm_free",
    "motion_from_records",
    "MIN_SPEED_SPREAD",
    "MIN_RATE_RAD_S",
]

#: a relative spread (std / mean) of the speed below this is "constant speed"
MIN_SPEED_SPREAD = 0.02
#: an angular rate below this [rad/s] (0.06°/s) at every photo is "no turn"
MIN_RATE_RAD_S = 1e-3


@dataclass(frozen=True)
class Latency:
    """The trajectory's motion at each exposure: ``velocity`` (N, 3) [m/s] in the object frame,
    ``rate`` (N, 3) [rad/s] the left tangent of body_from_object per second (None: the attitude
    rows are not moved), ``source`` the words saying where they came from."""

    velocity: np.ndarray
    rate: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        v = np.asarray(self.velocity, float)
        if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
            raise DataError(
                "latency: every photo needs a finite velocity (v_north, v_east, v_down or velocity_* columns, or times to difference)", key="estimate"
            )
        if self.rate is not None and not np.all(np.isfinite(np.asarray(self.rate, float))):
            raise DataError("latency: every photo needs a finite angular rate", key="estimate")


def position_design(latency: Latency, photos, column: int, dg: int) -> np.ndarray:
    """D (M, 3, dg): −v_i in column ``column`` (the GNSS rows of photos ``photos``)."""
    photos = np.asarray(photos, dtype=np.int64)
    design = np.zeros((len(photos), 3, dg))
    design[:, :, column] = -np.asarray(latency.velocity, float)[photos]
    return design


class LatencyAttitudePrior(AttitudePrior):
    """INS attitude at the stamped time: r = L·Log(R·R₀ᵀ·Exp(−ω_i·Δt)), Δt the global entry
    ``column`` of ``dg``."""

    def __init__(self, camera_index, body_from_world, sqrt_information, rate, column: int, dg: int):
        super().__init__(camera_index, body_from_world, sqrt_information)
        self.rate = np.asarray(rate, dtype=np.float64)[self.camera_index]
        self.column, self.dg = int(column), int(dg)

    def _latency_error(self, cameras, globals_):
        dt = float(np.asarray(globals_, dtype=np.float64)[self.column])
        q = so3.quaternion_from_vector(cameras[self.camera_index, :3])
        moved = so3.quaternion_multiply(self._inverse, so3.quaternion_from_vector(-self.rate * dt))
        return so3.vector_from_quaternion(so3.quaternion_multiply(q, moved))

    def residuals(self, cameras, globals_):
        """Whitened residuals (M, 3)."""
        return np.einsum("mij,mj->mi", self.sqrt_information, self._latency_error(cameras, globals_))

    def linearize(self, cameras, globals_):
        """(camera_index, r (M, 3), J_camera (M, 3, dc), J_global (M, 3, dg)): d/dδ = J_l⁻¹(r),
        d/dΔt = −J_r⁻¹(r)·ω = −J_l⁻¹(−r)·ω (a right perturbation)."""
        error = self._latency_error(cameras, globals_)
        jac = np.zeros((len(error), 3, cameras.shape[1]))
        jac[:, :, :3] = left_jacobian_inverse(error)
        jg = np.zeros((len(error), 3, self.dg))
        jg[:, :, self.column] = -np.einsum("mij,mj->mi", left_jacobian_inverse(-error), self.rate)
        w = self.sqrt_information
        return self.camera_index, np.einsum("mij,mj->mi", w, error), w @ jac, w @ jg


def lever_arm_free(problem) -> bool:
    """Whether ``problem`` estimates a lever arm: setting 'estimate' ``lever-arm`` (one camera),
    any camera's (a rig: ``lever-arm`` or ``lever-arm@camera``)."""
    if problem.rig is None:
        return "lever-arm" in problem.estimate
    return any("lever-arm" in cam.estimate for cam in problem.rig.cameras)


def check_separable(latency: Latency, photos, lever_arm_free: bool) -> None:
    """DataError where Δt cannot be told from an estimated lever arm: constant speed over the
    photos ``photos`` and no turn (module docstring)."""
    if not lever_arm_free:
        return
    speed = np.linalg.norm(np.asarray(latency.velocity, float)[photos], axis=1)
    spread = float(np.std(speed) / max(float(np.mean(speed)), 1e-12))
    turning = latency.rate is not None and float(np.max(np.linalg.norm(np.asarray(latency.rate, float)[photos], axis=1))) > MIN_RATE_RAD_S
    if spread < MIN_SPEED_SPREAD and not turning:
        raise DataError(
            f"latency: not separable from the lever arm: the speed is constant (spread {100 * spread:.2g} %) and there are no turns, so "
            "v·Δt is an along-track lever arm; photos at different speeds or in turns separate them (or hold the lever arm fixed)",
            key="estimate",
        )


def motion_from_records(time, reference, body_from_object, strip) -> tuple:
    """(velocity (N, 3) [m/s], rate (N, 3) [rad/s]) differenced from the neighbouring records in
    time within each strip ``strip`` (N,): central differences inside, one-sided at a strip's
    ends; ``reference`` (N, 3) the object-frame positions, ``body_from_object`` (N, 3, 3). A
    strip of one record: DataError (nothing to difference)."""
    time = np.asarray(time, float)
    reference = np.asarray(reference, float)
    rot = np.asarray(body_from_object, float)
    velocity, rate = np.zeros((len(time), 3)), np.zeros((len(time), 3))
    for k in np.unique(strip):
        rows = np.flatnonzero(np.asarray(strip) == k)
        rows = rows[np.argsort(time[rows], kind="stable")]
        if len(rows) < 2 or np.any(np.diff(time[rows]) <= 0):
            raise DataError(
                "latency: the velocities cannot be differenced: a strip has one record or repeated times (give v_north, v_east, v_down columns)", key="estimate"
            )
        before = np.concatenate([[rows[0]], rows[:-2], [rows[-2]]])
        after = np.concatenate([[rows[1]], rows[2:], [rows[-1]]])
        span = (time[after] - time[before])[:, None]
        velocity[rows] = (reference[after] - reference[before]) / span
        rate[rows] = so3.vector_from_matrix(rot[after] @ np.swapaxes(rot[before], 1, 2)) / span
    return velocity, rate
