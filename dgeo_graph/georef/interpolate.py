"""Trajectories interpolated to exposure events (the INS record of each photo).

A survey's INS data come as a trajectory at 50-200 Hz and an events file with the
exposure times; :func:`interpolate` turns them into one :class:`~dgeo_graph.records.InsRecords`
per photo, which the chain, the calibration and the exports consume. The trajectory is
anything with the reading interface of :class:`TrajectorySource` (the readers are in
:mod:`dgeo_graph.io.trajectory`); only the records next to the events are read. Frames,
names and units: the conventions spec in :mod:`dgeo_graph.geometry.rotations` (radians
inside; degrees only in files).

* exposure time = event time + ``latency`` [s] (latency may be negative);
* positions: linear in ECEF, or a cubic Hermite in ECEF when the trajectory has velocities
  (``position_method="auto"``) and they agree with the positions around the event (mean
  of the two epochs' velocities within 5 % + 0.05 m/s of the chord velocity; elsewhere
  ``auto`` stays linear, and an explicit ``hermite`` is an error naming the event). At
  50-200 Hz both agree to far below a millimetre for aircraft accelerations;
* SBET: the wander-angle sign is checked against the data at each event (see
  :func:`dgeo_graph.io.trajectory.read_sbet`), whatever the position method;
* attitude: SLERP (:func:`dgeo_graph.geometry.quaternions.slerp_matrix`) between the
  ``ecef_from_body`` of the two neighbouring epochs (no heading wrap problem, and the nav
  frame's own rotation between the epochs is accounted for), then ``nav_from_body`` at the
  interpolated position;
* the records read are checked: finite numbers, a latitude within +-pi/2 and a longitude
  within +-2*pi, a height within +-100 km, and for an SBET a time within +-1e10 s (GPS
  time in any of its forms) and end times that increase by at least 0.1 ms per record on
  average; the times of the two epochs around each event and of their neighbours must
  increase strictly (as every window an SBET's search reads must:
  :func:`dgeo_graph.io.trajectory.check_sbet_times`); otherwise the file is refused as
  damaged, naming the epoch index;
* an event before the first or after the last epoch, or between two epochs more than
  ``max_gap`` seconds apart, is an error naming the event.

The result's positions are in the trajectory's ``position_crs``.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.geodesy import ecef_from_geodetic, geodetic_from_ecef, nav_from_ecef
from dgeo_graph.geometry.quaternions import slerp_matrix
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body
from dgeo_graph.records import InsRecords

#: default largest spacing [s] of the two epochs around an event
DEFAULT_MAX_GAP = 0.5
POSITION_METHODS = ("auto", "linear", "hermite")
#: Hermite is used only where the mean of the two epochs' velocities matches the chord
#: velocity (p1 - p0) / dt to within REL * |chord| + ABS [m/s]
VELOCITY_TOLERANCE_REL = 0.05
VELOCITY_TOLERANCE_ABS = 0.05
#: the wander-angle sign of an SBET is checked where the horizontal speed exceeds this [m/s]
SBET_SIGN_MIN_SPEED = 1.0

#: plausibility of an SBET's times (GPS seconds of the week, GPS time since 1980, or
#: "adjusted" GPS time = GPS time - 1e9, which may be negative): |t| <= SBET_MAX_TIME [s];
#: the mean record interval at least SBET_MIN_MEAN_INTERVAL [s] (10 kHz; INS trajectories
#: come at 50-1000 Hz). Beyond them the file is refused as damaged or not an SBET.
SBET_MAX_TIME = 1e10
SBET_MIN_MEAN_INTERVAL = 1e-4


class TrajectorySource(Protocol):
    """What :func:`interpolate` reads of a trajectory (:class:`dgeo_graph.io.trajectory.Trajectory`).

    ``take(index)`` returns the columns (``time``, ``lat``, ``lon``, ``height``, ``roll``,
    ``pitch``, ``heading``; ``v_north``, ``v_east``, ``v_down`` when ``has_velocity``;
    ``sigma_roll`` ... when ``has_sigma``; an SBET's raw ``platform_heading``, ``wander``,
    ``v_x``, ``v_y``, ``v_z``) at those epochs [rad, m, s, m/s]; ``locate(t)`` the index k
    of the last epoch with time <= t, clipped to [0, n - 2]; ``kind`` is ``"sbet"`` or
    ``"csv"`` (garbage in an SBET may be a foreign file).
    """

    source: str
    position_crs: PositionCRS
    n: int
    has_velocity: bool
    has_sigma: bool
    kind: str

    def take(self, index) -> dict: ...

    def locate(self, t) -> np.ndarray: ...


def seconds_text(x) -> str:
    """A time [s] for a message: at most 9 decimals (1 ns), trailing zeros dropped but one
    decimal kept (``1059.995``, ``1005.0``), so that the float noise of a sum such as
    event time + latency (1059.9949999999453) does not show; no numpy repr; garbage
    (non-finite or beyond 1e12 s) in ``%g`` form."""
    x = float(x)
    if not (math.isfinite(x) and abs(x) < 1e12):
        return f"{x:.6g}"
    text = f"{x:.9f}".rstrip("0")
    if text.endswith("."):
        text += "0"
    return text.lstrip("-") if float(text) == 0 else text


def sbet_velocity_ned(v_x, v_y, v_z, wander):
    """Wander-frame velocity -> (v_north, v_east, v_down) [m/s].

    The wander frame's x axis lies at azimuth -wander (consistent with true heading =
    platform heading - wander), so north = v_x cos(w) + v_y sin(w), east = -v_x sin(w) +
    v_y cos(w).
    """
    c, s = np.cos(wander), np.sin(wander)
    return v_x * c + v_y * s, -v_x * s + v_y * c, np.asarray(v_z, float)


def _not_sbet_hint(trajectory: TrajectorySource) -> str:
    return " (a damaged SBET file, or not an SBET file)" if trajectory.kind == "sbet" else ""


#: largest |ellipsoidal height| of a trajectory epoch [m]: aircraft fly below 20 km; beyond
#: 100 km the numbers are a damaged file (and geodetic <-> ECEF loses its meaning)
MAX_HEIGHT_M = 100e3


def _check_epochs(trajectory: TrajectorySource, index, epochs: dict, ids=None) -> None:
    """Refuse epochs (the records read) with a non-finite number, or a latitude/longitude
    that cannot be one [rad]; the message names the file, the epoch index and the event."""
    index = np.asarray(index).reshape(-1)
    for key, values in epochs.items():
        values = np.asarray(values, float)
        bad = ~np.isfinite(values)
        what = "is not a finite number"
        if not bad.any() and key in ("lat", "lon"):
            limit = np.pi / 2 if key == "lat" else 2 * np.pi
            bad = np.abs(values) > limit * (1 + 1e-12)
            what = f"is beyond +-{'pi/2' if key == 'lat' else '2*pi'} rad"
        if not bad.any() and key == "height":
            bad = np.abs(values) > MAX_HEIGHT_M
            what = f"m is not a height of a survey flight (beyond +-{MAX_HEIGHT_M:g} m)"
        if not bad.any() and key == "time" and trajectory.kind == "sbet":
            bad = np.abs(values) > SBET_MAX_TIME
            what = f"s is not a GPS time (beyond +-{SBET_MAX_TIME:g} s)"
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            near = f" (next to event {ids[j % len(ids)]!r})" if ids else ""
            raise InputError(f"{trajectory.source}: epoch {int(index[j])}: {key} {float(values[j]):.6g} {what}{near}{_not_sbet_hint(trajectory)}")


def _check_neighbour_times(trajectory: TrajectorySource, ids, index, times) -> None:
    """Refuse times (N, 4) of the epochs ``index`` (N, 4: k - 1, k, k + 1, k + 2, clipped to
    the file) around each event that are not finite or do not increase strictly: a repeated
    or decreasing time next to an event means a record out of place (decimetres of position
    error, silently), in an SBET too, which is never read whole."""
    with np.errstate(invalid="ignore"):
        bad = (np.diff(index, axis=-1) > 0) & ~(np.diff(times, axis=-1) > 0)
    if bad.any():
        j, c = (int(v) for v in np.argwhere(bad)[0])
        a, b = int(index[j, c]), int(index[j, c + 1])
        raise InputError(
            f"{trajectory.source}: epoch {b}: time {seconds_text(times[j, c + 1])} s does not follow epoch {a}'s "
            f"{seconds_text(times[j, c])} s (next to event {ids[j]!r}); a trajectory's times must increase strictly{_not_sbet_hint(trajectory)}"
        )


def _brackets(trajectory: TrajectorySource, ids, t, max_gap: float):
    """Index k of the epoch at or before each time t (so that t lies in [t_k, t_k+1]),
    checking the end records, range and gaps, and that the records read are finite; reads
    only the end records and the neighbouring records."""
    n = trajectory.n
    if n < 2:
        raise InputError(f"{trajectory.source}: the trajectory has {n} epoch; at least 2 are needed to interpolate")
    end_index = np.array([0, n - 1])
    end_records = trajectory.take(end_index)
    _check_epochs(trajectory, end_index, end_records)
    t_first, t_last = float(end_records["time"][0]), float(end_records["time"][1])
    if not t_first < t_last:
        raise InputError(
            f"{trajectory.source}: the times do not increase from the first epoch to the last "
            f"({seconds_text(t_first)} .. {seconds_text(t_last)} s){_not_sbet_hint(trajectory)}"
        )
    if trajectory.kind == "sbet" and (t_last - t_first) / (n - 1) < SBET_MIN_MEAN_INTERVAL:
        raise InputError(
            f"{trajectory.source}: {n} records span only {t_last - t_first:.3g} s, more than "
            f"{1 / SBET_MIN_MEAN_INTERVAL:g} records per second{_not_sbet_hint(trajectory)}"
        )
    for pid, te in zip(ids, t):
        if not (t_first <= te <= t_last):
            raise InputError(
                f"event {pid!r}: exposure time {seconds_text(te)} s is outside the trajectory {trajectory.source} "
                f"({seconds_text(t_first)} .. {seconds_text(t_last)} s)"
            )
    k = trajectory.locate(t)  # a few small windows per event, never the whole time column
    m = len(k)
    # the bracket and the epoch either side of it, read together (one run of 4 records)
    before, after = np.maximum(k - 1, 0), np.minimum(k + 2, n - 1)
    read = trajectory.take(np.concatenate([k, k + 1, before, after]))
    both = {key: v[: 2 * m] for key, v in read.items()}
    _check_epochs(trajectory, np.concatenate([k, k + 1]), both, ids)
    t0, t1 = both["time"][:m], both["time"][m:]
    _check_neighbour_times(trajectory, ids, np.stack([before, k, k + 1, after], -1), np.stack([read["time"][2 * m : 3 * m], t0, t1, read["time"][3 * m :]], -1))
    hint = _not_sbet_hint(trajectory)
    for j, pid in enumerate(ids):
        if not (t1[j] > t0[j]):
            raise InputError(
                f"{trajectory.source}: time does not increase at epoch {int(k[j])} (next to event {pid!r}); a trajectory must be sorted by time{hint}"
            )
        if not (t0[j] <= t[j] <= t1[j]):
            raise InputError(f"{trajectory.source}: time is not sorted around epoch {int(k[j])} (next to event {pid!r}){hint}")
        if t1[j] - t0[j] > max_gap:
            raise InputError(
                f"event {pid!r}: exposure time {seconds_text(t[j])} s falls in a gap of {float(t1[j] - t0[j]):.6g} s of the trajectory "
                f"{trajectory.source} ({seconds_text(t0[j])} .. {seconds_text(t1[j])} s), longer than the largest allowed gap {float(max_gap):g} s"
            )
    first = {key: v[:m] for key, v in both.items()}
    second = {key: v[m:] for key, v in both.items()}
    return k, first, second


def _ecef_velocity(epoch: dict):
    v_ned = np.stack([epoch["v_north"], epoch["v_east"], epoch["v_down"]], axis=-1)
    ecef_from_nav = np.swapaxes(nav_from_ecef(epoch["lat"], epoch["lon"]), -1, -2)
    return np.einsum("...ij,...j->...i", ecef_from_nav, v_ned)


def _velocity_tolerance(chord):
    """Largest misfit [m/s] of the mean velocity of two epochs from their chord velocity."""
    return VELOCITY_TOLERANCE_REL * np.linalg.norm(chord, axis=-1) + VELOCITY_TOLERANCE_ABS


def _check_wander_sign(trajectory: TrajectorySource, ids, k, a: dict, b: dict, chord) -> None:
    """Refuse an SBET whose velocities agree with the track of its positions only with the
    opposite wander-angle sign (true heading = platform heading + wander): SBET velocities
    are in the wander frame, whose x axis platform heading is measured from, so such a file
    would give headings wrong by twice the wander angle. Checked only where the two signs
    can be told apart: horizontal speed > SBET_SIGN_MIN_SPEED and the two signs' velocities
    more than twice the tolerance apart (which needs a wander angle away from 0)."""

    def mean_velocity(sign):
        epochs, speeds = [], []
        for e in (a, b):
            vn, ve, vd = sbet_velocity_ned(e["v_x"], e["v_y"], e["v_z"], sign * e["wander"])
            epochs.append(_ecef_velocity({"lat": e["lat"], "lon": e["lon"], "v_north": vn, "v_east": ve, "v_down": vd}))
            speeds.append(np.hypot(vn, ve))
        return 0.5 * (epochs[0] + epochs[1]), np.minimum(*speeds)

    ours, speed = mean_velocity(1.0)
    other, _ = mean_velocity(-1.0)
    tol = _velocity_tolerance(chord)
    misfit_ours = np.linalg.norm(ours - chord, axis=-1)
    misfit_other = np.linalg.norm(other - chord, axis=-1)
    apart = np.linalg.norm(ours - other, axis=-1)
    wrong = (speed > SBET_SIGN_MIN_SPEED) & (apart > 2 * tol) & (misfit_ours > tol) & (misfit_other <= tol)
    if np.any(wrong):
        j = int(np.flatnonzero(wrong)[0])
        w = float(np.degrees(0.5 * (a["wander"][j] + b["wander"][j])))
        raise InputError(
            f"{trajectory.source}: event {ids[j]!r} (epochs {int(k[j])}..{int(k[j]) + 1}, wander angle {w:.3f} deg): "
            f"the velocities agree with the positions only if true heading = platform heading + wander angle "
            f"(misfit {misfit_other[j]:.3g} m/s, against {misfit_ours[j]:.3g} m/s with the Applanix convention "
            f"true heading = platform heading - wander angle this reader uses); the file does not follow that "
            f"convention, and its headings would be wrong by twice the wander angle"
        )


def _positions(trajectory: TrajectorySource, ids, t, u, a: dict, b: dict, k, position_method: str, hermite: bool) -> tuple:
    """Geodetic lat, lon, height (N,) at the exposures: linear in ECEF, or (``hermite``) a
    cubic Hermite where the epochs' velocities agree with their positions (see the module
    docstring; an explicit ``position_method="hermite"`` refuses where they do not)."""
    dt = b["time"] - a["time"]
    ell = trajectory.position_crs.ellipsoid
    p0 = np.stack(ecef_from_geodetic(a["lat"], a["lon"], a["height"], ell), axis=-1)
    p1 = np.stack(ecef_from_geodetic(b["lat"], b["lon"], b["height"], ell), axis=-1)
    uu = u[:, None]
    p = p0 + uu * (p1 - p0)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # dt of 1e-300 s: inf, fails the checks below
        chord = (p1 - p0) / dt[:, None]
    if "wander" in a:  # SBET: whatever the position method, the heading depends on the sign
        _check_wander_sign(trajectory, ids, k, a, b, chord)
    if hermite:
        v0, v1 = _ecef_velocity(a), _ecef_velocity(b)
        # the velocities must agree with the positions (velocities of another point would
        # bend the curve by centimetres)
        misfit = np.linalg.norm(0.5 * (v0 + v1) - chord, axis=-1)
        ok = misfit <= _velocity_tolerance(chord)
        if position_method == "hermite" and not np.all(ok):
            j = int(np.flatnonzero(~ok)[0])
            raise InputError(
                f"event {ids[j]!r}: the trajectory's velocities disagree with its positions by {misfit[j]:.3g} m/s "
                f"around the exposure; cannot interpolate positions with them (use linear interpolation)"
            )
        h00 = 2 * uu**3 - 3 * uu**2 + 1
        h10 = uu**3 - 2 * uu**2 + uu
        h01 = -2 * uu**3 + 3 * uu**2
        h11 = uu**3 - uu**2
        ph = h00 * p0 + h10 * dt[:, None] * v0 + h01 * p1 + h11 * dt[:, None] * v1
        p = np.where(ok[:, None], ph, p)
    lat, lon, h = geodetic_from_ecef(p[:, 0], p[:, 1], p[:, 2], ell)
    lat, lon, h = (np.atleast_1d(np.asarray(v, float)) for v in (lat, lon, h))
    bad = np.flatnonzero(~np.isfinite(lat + lon + h))
    if bad.size:  # the last guard: never an INS file of NaN
        j = int(bad[0])
        raise InputError(f"event {ids[j]!r}: the trajectory {trajectory.source} gives no finite position at {seconds_text(t[j])} s{_not_sbet_hint(trajectory)}")
    return lat, lon, h


def _attitudes(u, a: dict, b: dict, lat, lon) -> tuple:
    """Roll, pitch, heading (N,) [rad] at the exposures: SLERP of ecef_from_body between the
    two epochs, then nav_from_body at the interpolated position."""
    ecef_from_body_0 = np.swapaxes(nav_from_ecef(a["lat"], a["lon"]), -1, -2) @ nav_from_body(a["roll"], a["pitch"], a["heading"])
    ecef_from_body_1 = np.swapaxes(nav_from_ecef(b["lat"], b["lon"]), -1, -2) @ nav_from_body(b["roll"], b["pitch"], b["heading"])
    nav_from_body_t = nav_from_ecef(lat, lon) @ slerp_matrix(ecef_from_body_0, ecef_from_body_1, u)
    return roll_pitch_heading_from_nav_from_body(nav_from_body_t)


def _sigmas(trajectory: TrajectorySource, ids, t, u, a: dict, b: dict):
    """The attitude sigmas (N, 3) [rad] interpolated linearly, or None without sigma columns."""
    if not trajectory.has_sigma:
        return None
    uu = u[:, None]
    s0 = np.stack([a["sigma_roll"], a["sigma_pitch"], a["sigma_heading"]], -1)
    s1 = np.stack([b["sigma_roll"], b["sigma_pitch"], b["sigma_heading"]], -1)
    sigma = s0 + uu * (s1 - s0)
    # both epochs around the event must have a sigma: an aligning epoch's 0 would make
    # the interpolated sigma u*s, arbitrarily small, and over-weight the photo
    bad = np.argwhere(~(((s0 > 0) | (uu >= 1)) & ((s1 > 0) | (uu <= 0))))  # only epochs with weight
    if bad.size:  # the INS file written from it could not be read back, nor the sigmas used
        j, c = (int(v) for v in bad[0])
        raise InputError(
            f"event {ids[j]!r}: the trajectory {trajectory.source} has {('sigma_roll', 'sigma_pitch', 'sigma_heading')[c]} = 0 "
            f"at an epoch next to the exposure time {seconds_text(t[j])} s; a standard deviation must be > 0 around the events "
            f"(or leave the sigma columns out)"
        )
    return sigma


def interpolate(
    trajectory: TrajectorySource,
    ids,
    event_times,
    latency: float = 0.0,
    max_gap: float = DEFAULT_MAX_GAP,
    position_method: str = "auto",
) -> InsRecords:
    """INS records at exposure events: see the module docstring.

    ``ids`` (N,) and ``event_times`` (N,) [s]; exposure time = event time + ``latency``
    [s]; ``position_method``: ``auto`` (Hermite when the trajectory has velocities, else
    linear), ``linear`` or ``hermite``. Raises :class:`~dgeo_graph.errors.InputError` naming
    the event for events outside the trajectory or in a gap longer than ``max_gap`` [s].
    """
    if position_method not in POSITION_METHODS:
        raise ValueError(f"unknown position_method {position_method!r}; expected one of {', '.join(POSITION_METHODS)}")
    ids = tuple(str(i) for i in ids)
    latency, max_gap = float(latency), float(max_gap)
    if not np.isfinite(latency):
        raise InputError(f"latency must be a finite number of seconds, got {latency!r}", key="latency")
    if not (max_gap > 0 and np.isfinite(max_gap)):
        raise InputError(f"the largest allowed gap must be a positive number of seconds, got {max_gap!r}", key="max_gap")
    t = np.asarray(event_times, dtype=float).reshape(-1) + latency
    if len(ids) != t.size:
        raise ValueError("ids and event_times differ in length")
    if t.size == 0:
        raise InputError("no events to interpolate")
    hermite = position_method == "hermite" or (position_method == "auto" and trajectory.has_velocity)
    if hermite and not trajectory.has_velocity:
        raise InputError(f"{trajectory.source}: Hermite interpolation needs velocities (v_north, v_east, v_down)")
    k, a, b = _brackets(trajectory, ids, t, max_gap)
    u = (t - a["time"]) / (b["time"] - a["time"])
    lat, lon, h = _positions(trajectory, ids, t, u, a, b, k, position_method, hermite)
    roll, pitch, heading = _attitudes(u, a, b, lat, lon)
    sigma = _sigmas(trajectory, ids, t, u, a, b)
    out_crs = trajectory.position_crs
    positions = np.stack(out_crs.positions_from_geodetic(lat, lon, h), axis=-1)
    return InsRecords(
        ids=ids,
        roll=np.atleast_1d(roll),
        pitch=np.atleast_1d(pitch),
        heading=np.atleast_1d(heading),
        lat=lat,
        lon=lon,
        height=h,
        positions=positions,
        position_crs=out_crs,
        source=f"{trajectory.source} at events",
        sigma=sigma,
        time=t,
    )
