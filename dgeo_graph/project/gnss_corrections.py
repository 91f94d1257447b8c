"""The GNSS/INS records of the exposures corrected by a bundle's GNSS bias and time offset
(issue 20): what ``dgeo bundle --eo`` writes beside the adjusted EO, and what ``dgeo georef``
applies from a BUNDLE.json (:mod:`dgeo_graph.project.georef_gnss`).

The bundle's model (:mod:`dgeo_graph.estimate.bundle.gnss_bias`,
:mod:`dgeo_graph.estimate.bundle.latency`): the GNSS position of photo i in strip k observes
X_ref,i + s_k + d_k·(t_i − t̄_k) − v_i·Δt and its INS attitude (body_from_object) is
R₀,i = Exp(−ω_i·Δt)·R_i, X_ref,i and R_i the trajectory's at the exposure. The corrected record
of the exposure is therefore

    X_i = X_gnss,i − s_k − d_k·(t_i − t̄_k) + v_i·Δt          R_i = Exp(ω_i·Δt)·R₀,i

with v_i (object frame [m/s]) and ω_i (the left tangent of body_from_object per second) the
trajectory's motion at the exposure, Δt BUNDLE.json's ``latency_s``.
"""

from __future__ import annotations

import numpy as np

from dgeo_graph.geometry.rotations import exp_so3, nav_from_body, roll_pitch_heading_from_nav_from_body

__all__ = ["correct_records", "body_from_object_of", "angles_of", "bundle_corrected_records", "bundle_corrected_trajectory"]


def body_from_object_of(object_from_nav, roll, pitch, heading) -> np.ndarray:
    """body_from_object (N, 3, 3) of INS attitudes [rad] at photos with ``object_from_nav``."""
    return np.swapaxes(np.asarray(object_from_nav, float) @ nav_from_body(roll, pitch, heading), -1, -2)


def angles_of(object_from_nav, body_from_object, heading_near) -> tuple:
    """(roll, pitch, heading) [rad] of ``body_from_object`` (N, 3, 3), the heading within half a
    turn of ``heading_near`` (the record's own range: 0 … 360° stays so)."""
    nav_body = np.swapaxes(np.asarray(object_from_nav, float), -1, -2) @ np.swapaxes(np.asarray(body_from_object, float), -1, -2)
    roll, pitch, heading = roll_pitch_heading_from_nav_from_body(nav_body)
    near = np.asarray(heading_near, float)
    return roll, pitch, near + np.angle(np.exp(1j * (heading - near)))


def correct_records(reference_object, body_from_object, bias=None, velocity=None, rate=None, latency_s=None) -> tuple:
    """(X (N, 3), R (N, 3, 3), correction (N, 3)) of the records ``reference_object`` (N, 3)
    [m] and ``body_from_object`` (N, 3, 3): ``bias`` (N, 3) [m] the GNSS bias of each photo
    (s_k + d_k·(t_i − t̄_k); None: none), ``velocity`` (N, 3) [m/s] and ``rate`` (N, 3)
    [rad/s] (None: the attitudes are not moved) with the time offset ``latency_s`` [s]
    (None: none); ``correction`` = X − X_gnss (module docstring)."""
    x = np.asarray(reference_object, float)
    r = np.asarray(body_from_object, float)
    correction = np.zeros_like(x)
    if bias is not None:
        correction = correction - np.asarray(bias, float)
    if latency_s is not None:
        correction = correction + np.asarray(velocity, float) * float(latency_s)
        if rate is not None:
            r = exp_so3(np.asarray(rate, float) * float(latency_s)) @ r
    return x + correction, r, correction


def _bias_of_photos(bias, groups) -> np.ndarray:
    """s_k + d_k·(t_i − t̄_k) (N, 3) of a GnssBias ``bias`` and the adjustment's ``groups``."""
    k = bias.group_of()
    shifts = np.array([g["shift_m"] for g in groups], float)
    out = shifts[k]
    if groups[0]["drift_m_per_s"] is not None:
        out = out + np.array([g["drift_m_per_s"] for g in groups], float)[k] * bias.centred_time()[:, None]
    return out


def bundle_corrected_records(problem, adjustment) -> tuple:
    """(X (N, 3), R (N, 3, 3), correction (N, 3)) of :func:`correct_records`: the measured GNSS
    positions and INS attitudes of the bundle ``problem`` (its ``gnss_bias`` and ``latency``)
    corrected by the ``adjustment``'s estimated bias and time offset, in the object frame."""
    bias, lat = problem.gnss_bias, problem.latency
    body = body_from_object_of(problem.object_from_nav, problem.roll, problem.pitch, problem.heading)
    dt = None if lat is None else float(adjustment.latency["latency_s"])
    per_photo = None if bias is None else _bias_of_photos(bias, adjustment.gnss_bias)
    return correct_records(problem.reference_object, body, per_photo, None if lat is None else lat.velocity, None if lat is None else lat.rate, dt)


def bundle_corrected_trajectory(block, problem, adjustment, extras):
    """The :class:`~dgeo_graph.io.eo_tables.CorrectedTrajectory` of a bundle that estimated a
    GNSS bias or a time offset (``extras``: :class:`~dgeo_graph.project.gnss_ins.GnssInsParameters`),
    None otherwise: each photo's GNSS/INS record corrected by them (module docstring), in the
    INS file's CRS and angle unit."""
    from dgeo_graph.io.eo_tables import CorrectedTrajectory
    from dgeo_graph.project.block import crs_positions

    bias, lat = extras.bias, extras.latency
    if bias is None and lat is None:
        return None
    x, r, correction = bundle_corrected_records(problem, adjustment)
    dt = None if lat is None else float(adjustment.latency["latency_s"])
    roll, pitch, heading = angles_of(problem.object_from_nav, r, problem.heading)
    words = []
    if bias is not None:
        words.append(
            f"minus the GNSS {'shift and drift' if adjustment.gnss_bias[0]['drift_m_per_s'] is not None else 'shift'} of its strip (BUNDLE.json gnss_bias)"
        )
    if lat is not None:
        moved = "position + v·Δt, attitude turned by its angular rate·Δt" if lat.rate is not None else "position + v·Δt, attitude not moved (no angular rates)"
        words.append(f"moved by the time offset Δt = {dt:.9g} s (BUNDLE.json latency_s; {moved})")
    return CorrectedTrajectory(
        positions=crs_positions(block.frame, block.ins.position_crs, x),
        angles=np.stack([roll, pitch, heading], axis=-1),
        angle_unit=block.settings.ins_angle_unit,
        correction=correction,
        strip=None if bias is None else tuple(str(bias.groups[k]) for k in bias.group_of()),
        words="; ".join(words),
    )
