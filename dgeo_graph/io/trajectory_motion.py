"""The trajectory's motion at the exposures: the velocity and the body-frame angular rate that
the bundle's time offset needs (issue 20; :mod:`dgeo_graph.estimate.bundle.latency`), read from
the trajectory the INS records were interpolated from (settings 'trajectory', 'events').

* **SBET**: ``v_north, v_east, v_down`` from its wander-frame velocity (as the reader gives
  them, :func:`~dgeo_graph.io.trajectory.read_sbet`) and its ``x, y, z body angular rate``
  fields [rad/s] (body frame: x forward, y right, z down), both interpolated linearly between
  the two records around each exposure. The records are read one by one (a memory map indexed
  at those records only, never the whole file).
* **CSV trajectory**: ``v_north, v_east, v_down`` columns interpolated likewise, else the
  positions differenced between the two epochs (ECEF, turned into the local level of the first);
  the angular rate differenced from the attitudes of the two epochs,
  ω_b = Log(C_b^n(a)ᵀ·C_b^n(b)) / (t_b − t_a) (at 50-200 Hz the mean rate over one interval is
  the rate at the exposure to ½·|ω'|·Δt).

The local level's own turn between epochs (earth and transport rate, below 1e-4 rad/s) is not
part of the rates; over a time offset of milliseconds it is below 1e-6 rad.
"""

from __future__ import annotations

import os

import numpy as np

from dgeo_graph.geometry.geodesy import ecef_from_geodetic, nav_from_ecef
from dgeo_graph.geometry.rotations import log_so3, nav_from_body
from dgeo_graph.io.trajectory import read_trajectory, sbet_records

__all__ = ["motion_at", "VELOCITY", "RATES"]

VELOCITY = ("v_north", "v_east", "v_down")
#: an SBET's body angular rate fields
RATES = ("rate_x", "rate_y", "rate_z")


def motion_at(path, times, fmt=None, crs=None, angle_unit: str = "deg") -> tuple:
    """(velocity (N, 3) [m/s] north, east, down, body-frame angular rate (N, 3) [rad/s], the
    words saying whence) of the trajectory ``path`` at the exposure ``times`` [s] (the times
    the records were interpolated at; inside the trajectory)."""
    traj = read_trajectory(path, fmt, crs, angle_unit)
    t = np.asarray(times, float)
    k = traj.locate(t)
    a, b = traj.take(k), traj.take(k + 1)
    dt = b["time"] - a["time"]
    u = ((t - a["time"]) / dt)[:, None]
    if traj.has_velocity:
        va, vb = (np.stack([c[n] for n in VELOCITY], -1) for c in (a, b))
        velocity = va + u * (vb - va)
        v_words = "velocities interpolated from the trajectory's " + ("SBET velocity fields" if traj.kind == "sbet" else "v_north, v_east, v_down columns")
    else:
        xa, xb = (np.stack(ecef_from_geodetic(c["lat"], c["lon"], c["height"], traj.position_crs.ellipsoid), -1) for c in (a, b))
        velocity = np.einsum("nij,nj->ni", nav_from_ecef(a["lat"], a["lon"]), xb - xa) / dt[:, None]
        v_words = "velocities differenced between the trajectory's epochs around each exposure"
    if traj.kind == "sbet":
        records = sbet_records(os.fspath(path))
        ra, rb = (np.stack([np.asarray(records[n][idx], float) for n in RATES], -1) for idx in (k, k + 1))
        rate = ra + u * (rb - ra)
        r_words = "angular rates interpolated from the SBET's body angular rate fields"
    else:
        ca = nav_from_body(a["roll"], a["pitch"], a["heading"])
        cb = nav_from_body(b["roll"], b["pitch"], b["heading"])
        rate = log_so3(np.swapaxes(ca, -1, -2) @ cb) / dt[:, None]
        r_words = "angular rates differenced between the trajectory's epochs around each exposure"
    return velocity, rate, f"{v_words}, {r_words}"
