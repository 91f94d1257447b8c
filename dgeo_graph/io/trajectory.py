"""Trajectories (Applanix SBET, ASCII/CSV) interpolated to exposure events.

A survey's INS data come as a trajectory at 50-200 Hz and an events file with the
exposure times; :func:`interpolate` turns them into one :class:`~dgeo_graph.records.InsRecords`
per photo, which the chain, the calibration and the exports consume. Frames, names and
units: the conventions spec in :mod:`dgeo_graph.rotations` (radians inside; degrees only in
files).

Readers
-------
:func:`read_sbet`   Applanix SBET: 17 little-endian float64 per record (136 bytes): time [s],
                    latitude, longitude [rad], ellipsoidal height [m], x, y, z velocity
                    [m/s] (wander-azimuth frame: x, y horizontal, z down), roll, pitch,
                    platform heading, wander angle [rad], x, y, z body acceleration
                    [m/s^2], x, y, z body angular rate [rad/s]. True heading = platform
                    heading - wander angle. Sources: the Applanix POSPac SBET description as
                    quoted in the project's issue 4 and DESIGN.md §5, and public third-party
                    readers of POSPac/PosPro SBET output, which state "True heading =
                    platform heading - wander angle"; no Applanix primary document was
                    available here. The wander frame's x axis then lies at azimuth -wander
                    (platform heading is measured from it), so the velocity is taken to
                    north/east with the same rotation (:func:`sbet_velocity_ned`). The data
                    guard a file that does otherwise: :func:`interpolate` refuses an SBET
                    whose velocities disagree with the track of its positions around an
                    event but would agree with the opposite sign (true heading = platform
                    heading + wander), where the two can be told apart (horizontal speed
                    > 1 m/s, wander angle far enough from 0); a stationary or zero-wander
                    file cannot tell and passes. ``tests/test_trajectory.py`` checks on
                    synthetic files with a non-zero wander angle that the true heading, the
                    velocities and the track of the positions agree with each other, and
                    that a file of the opposite convention is refused. The file is not read whole: each
                    event's epoch is found by an interpolation search (SBET's rate is
                    near-uniform; a bisection step whenever a guess does not halve the
                    interval) over small positioned reads (``os.pread`` of a window of
                    records), and only the records next to each event are read. Nothing is
                    memory-mapped for this (page faults on a map pull in whole read-ahead
                    blocks: a binary search on a mapped 1 GB file left 270 MB resident for
                    20 events and the whole file for 2000), so a multi-gigabyte file costs
                    time and memory in proportion to the number of events, not its size.
                    What is read is checked (:func:`interpolate`): the two end records and
                    the records next to each event must hold finite numbers, a latitude
                    within +-pi/2 and a longitude within +-2*pi, a time within +-1e10 s
                    (GPS time in any of its forms); the end times must increase, by at least
                    0.1 ms per record on average. Otherwise the file is refused as damaged or
                    not an SBET file, naming the epoch index.
:func:`read_trajectory_csv`  ASCII/CSV by header names: ``time``, the position columns of
                    the CRS (as in :mod:`dgeo_graph.io`), ``roll, pitch, heading`` (true
                    heading) in the unit named; optional ``sigma_roll, sigma_pitch,
                    sigma_heading`` (same unit) and ``v_north, v_east, v_down`` [m/s].
:func:`read_events_csv`  ``id, time``.

Interpolation (:func:`interpolate`)
-----------------------------------
* exposure time = event time + ``latency`` [s] (latency may be negative);
* positions: linear in ECEF, or a cubic Hermite in ECEF when the trajectory has velocities
  (``position_method="auto"``) and they agree with the positions around the event (mean
  of the two epochs' velocities within 5 % + 0.05 m/s of the chord velocity; elsewhere
  ``auto`` stays linear, and an explicit ``hermite`` is an error naming the event). At
  50-200 Hz both agree to far below a millimetre for aircraft accelerations;
* SBET: the wander-angle sign is checked against the data at each event (see
  :func:`read_sbet` above), whatever the position method;
* attitude: SLERP between the quaternions of ``ecef_from_body`` of the two neighbouring
  epochs (no heading wrap problem, and the nav frame's own rotation between the epochs is
  accounted for), then ``nav_from_body`` at the interpolated position;
* an event before the first or after the last epoch, or between two epochs more than
  ``max_gap`` seconds apart, is an error naming the event.

The result's ``position_crs`` is EPSG:4979 (WGS 84 geographic 3D, ellipsoidal heights)
when the trajectory is on the WGS 84 ellipsoid (SBET, or a CSV in a WGS 84 based CRS);
a CSV trajectory on another ellipsoid keeps its own CRS (no datum shift is applied).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from dataclasses import dataclass

import numpy as np

from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.geodesy import WGS84, ecef_from_geodetic, geodetic_from_ecef, nav_from_ecef
from dgeo_graph.errors import InputError
from dgeo_graph.io.tables import atomic_writer, id_column, number_column, read_table, require_columns
from dgeo_graph.records import InsRecords
from dgeo_graph.geometry.rotations import nav_from_body, roll_pitch_heading_from_nav_from_body
from dgeo_graph.units import check_unit, from_rad, to_rad

#: the 17 fields of an SBET record, in file order
SBET_FIELDS = (
    "time",
    "lat",
    "lon",
    "height",
    "v_x",
    "v_y",
    "v_z",
    "roll",
    "pitch",
    "platform_heading",
    "wander",
    "acc_x",
    "acc_y",
    "acc_z",
    "rate_x",
    "rate_y",
    "rate_z",
)
SBET_DTYPE = np.dtype([(name, "<f8") for name in SBET_FIELDS])
SBET_RECORD_BYTES = SBET_DTYPE.itemsize  # 136

#: default largest spacing [s] of the two epochs around an event
DEFAULT_MAX_GAP = 0.5
POSITION_METHODS = ("auto", "linear", "hermite")
#: Hermite is used only where the mean of the two epochs' velocities matches the chord
#: velocity (p1 - p0) / dt to within REL * |chord| + ABS [m/s]
VELOCITY_TOLERANCE_REL = 0.05
VELOCITY_TOLERANCE_ABS = 0.05
#: the wander-angle sign of an SBET is checked where the horizontal speed exceeds this [m/s]
SBET_SIGN_MIN_SPEED = 1.0
OUTPUT_CRS = "EPSG:4979"


@dataclass(frozen=True)
class Trajectory:
    """A time series of positions and attitudes, read lazily.

    ``columns`` maps names (``time``, ``lat``, ``lon``, ``height``, ``roll``, ``pitch``,
    ``heading`` and optionally ``v_north``, ``v_east``, ``v_down``, ``sigma_roll`` ...) to
    arrays (possibly memory-mapped views); angles [rad], lengths [m], time [s]. Use
    :meth:`take` to read some epochs; nothing here touches the whole file.
    """

    source: str
    position_crs: PositionCRS
    n: int
    _take: object  # callable(index array) -> dict of arrays
    has_velocity: bool
    has_sigma: bool
    time: np.ndarray  # (n,) in memory, or (SBET) a memmap view: do not search it, use locate
    _time_window: object = None  # callable() -> read(start, stop) (times of epochs start..stop-1) with .close(); None: search self.time
    kind: str = "csv"  # "sbet" or "csv" (for messages: garbage in an SBET may be a foreign file)

    def __len__(self) -> int:
        return self.n

    def take(self, index) -> dict:
        """Columns at the epochs ``index`` (integer array) as a dict of (k,) arrays."""
        return self._take(np.asarray(index, dtype=np.int64))

    def locate(self, t) -> np.ndarray:
        """Index k of the last epoch with time <= t for each time ``t`` (as
        ``searchsorted(time, t, "right") - 1``), clipped to [0, n - 2]; ``t`` within the
        trajectory's time range. Reads O(log log n) small windows per time on a lazily read
        trajectory (SBET), never the whole time column."""
        t = np.asarray(t, dtype=float).reshape(-1)
        if self._time_window is None:
            return np.clip(np.searchsorted(self.time, t, side="right") - 1, 0, self.n - 2)
        read = self._time_window()
        try:
            return _interpolation_search(read, self.n, t)
        finally:
            read.close()


# --------------------------------------------------------------------------------------
# SBET
# --------------------------------------------------------------------------------------


def sbet_records(path) -> np.memmap:
    """The SBET file as a read-only memory-mapped structured array (fields :data:`SBET_FIELDS`).

    Raises :class:`~dgeo_graph.io.InputError` when the file is missing, empty, or its
    size is not a whole number of 136-byte records (a truncated or foreign file).
    """
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such SBET file") from None
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, expected an SBET file")
    if size == 0:
        raise InputError(f"{path}: empty file, expected SBET records of {SBET_RECORD_BYTES} bytes")
    if size % SBET_RECORD_BYTES:
        raise InputError(
            f"{path}: size {size} bytes is not a multiple of the SBET record size {SBET_RECORD_BYTES} "
            f"(17 float64): truncated, or not an SBET file ({size // SBET_RECORD_BYTES} whole records "
            f"and {size % SBET_RECORD_BYTES} bytes left over)"
        )
    return np.memmap(path, dtype=SBET_DTYPE, mode="r")


def sbet_true_heading(platform_heading, wander):
    """True heading [rad] = platform heading - wander angle (Applanix SBET), wrapped to (-pi, pi]."""
    h = np.asarray(platform_heading, float) - np.asarray(wander, float)
    return np.arctan2(np.sin(h), np.cos(h))


def sbet_velocity_ned(v_x, v_y, v_z, wander):
    """Wander-frame velocity -> (v_north, v_east, v_down) [m/s].

    The wander frame's x axis lies at azimuth -wander (consistent with true heading =
    platform heading - wander), so north = v_x cos(w) + v_y sin(w), east = -v_x sin(w) +
    v_y cos(w).
    """
    c, s = np.cos(wander), np.sin(wander)
    return v_x * c + v_y * s, -v_x * s + v_y * c, np.asarray(v_z, float)


#: plausibility of an SBET's times (GPS seconds of the week, GPS time since 1980, or
#: "adjusted" GPS time = GPS time - 1e9, which may be negative): |t| <= SBET_MAX_TIME [s];
#: the mean record interval at least SBET_MIN_MEAN_INTERVAL [s] (10 kHz; INS trajectories
#: come at 50-1000 Hz). Beyond them the file is refused as damaged or not an SBET.
SBET_MAX_TIME = 1e10
SBET_MIN_MEAN_INTERVAL = 1e-4

#: records read around an interpolation-search guess (2 * SEARCH_WINDOW + 1 records, 8.7 kB)
SEARCH_WINDOW = 32


def _pread(fh, nbytes: int, offset: int) -> bytes:
    if hasattr(os, "pread"):
        return os.pread(fh.fileno(), nbytes, offset)
    fh.seek(offset)  # pragma: no cover  (Windows)
    return fh.read(nbytes)


class _SbetReader:
    """Positioned reads of whole SBET records (no memory map, see the module docstring)."""

    def __init__(self, path: str, n: int):
        self.path = path
        self.n = n

    def _read(self, fh, start: int, stop: int) -> np.ndarray:
        nbytes = (stop - start) * SBET_RECORD_BYTES
        data = _pread(fh, nbytes, start * SBET_RECORD_BYTES)
        if len(data) != nbytes:
            raise InputError(f"{self.path}: the SBET file got shorter while it was read (records {start}..{stop - 1} of {self.n})")
        return np.frombuffer(data, dtype=SBET_DTYPE)

    def records(self, index: np.ndarray) -> np.ndarray:
        """The records at ``index`` (any order, repeats allowed): one read per run of
        consecutive indices."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        if index.size and (index.min() < 0 or index.max() >= self.n):
            raise IndexError(f"epoch index out of range 0..{self.n - 1}")
        unique = np.unique(index)
        out = np.empty(unique.size, dtype=SBET_DTYPE)
        if unique.size:
            breaks = np.flatnonzero(np.diff(unique) != 1) + 1
            starts = np.concatenate([[0], breaks])
            stops = np.concatenate([breaks, [unique.size]])
            with open(self.path, "rb") as fh:
                for a, b in zip(starts.tolist(), stops.tolist()):
                    out[a:b] = self._read(fh, int(unique[a]), int(unique[a]) + (b - a))
        return out[np.searchsorted(unique, index)]

    def time_window(self):
        """A callable (start, stop) -> times of records start..stop-1 reading one open file;
        call its ``close()`` when done."""
        fh = open(self.path, "rb")

        def window(start, stop):
            return self._read(fh, start, stop)["time"].astype(float)

        window.close = fh.close
        return window


def _interpolation_search(read, n: int, t: np.ndarray) -> np.ndarray:
    """k = searchsorted(time, t, "right") - 1 clipped to [0, n - 2], reading only windows of
    the time column: guess the index by linear interpolation between the interval's end
    times, read SEARCH_WINDOW records either side, narrow the interval; bisect instead
    whenever a step did not halve it (so at most ~2 log2(n) windows even on odd data)."""
    ends = read(0, 1)[0], read(n - 1, n)[0]
    out = np.empty(t.size, dtype=np.int64)
    w = SEARCH_WINDOW
    for j, te in enumerate(t.tolist()):
        lo, hi, t_lo, t_hi = 0, n - 1, float(ends[0]), float(ends[1])
        bisect = False
        k = None
        for _ in range(4 * 64):
            if hi - lo <= 2 * w + 1:
                start, stop = lo, hi + 1
            else:
                if bisect or not (t_hi > t_lo):
                    g = (lo + hi) // 2
                else:
                    g = lo + int((te - t_lo) / (t_hi - t_lo) * (hi - lo))
                g = min(max(g, lo + w), hi - w)
                start, stop = g - w, g + w + 1
            times = read(start, stop)
            i = int(np.searchsorted(times, te, side="right")) - 1
            if 0 <= i < times.size - 1 or (i == times.size - 1 and stop == n):
                k = start + i
                break
            old = hi - lo
            if i < 0:  # te before the window
                hi, t_hi = start, float(times[0])
            else:  # te at or after the window's last epoch
                lo, t_lo = stop - 1, float(times[-1])
            if hi <= lo:  # unsorted times: give the neighbours, the caller refuses them
                k = lo
                break
            bisect = (hi - lo) > old // 2
        if k is None:  # pragma: no cover  (cannot happen: the interval halves at least every other step)
            raise AssertionError("interpolation search did not converge")
        out[j] = k
    return np.clip(out, 0, n - 2)


def read_sbet(path) -> Trajectory:
    """Open an Applanix SBET file (read lazily by positioned reads; see the module docstring)."""
    records = sbet_records(path)
    path = os.fspath(path)
    reader = _SbetReader(path, len(records))

    def take(index):
        r = reader.records(index)  # reads only these records
        with np.errstate(all="ignore"):  # garbage is refused by the caller, without warnings
            return _sbet_columns(r)

    def _sbet_columns(r):
        vn, ve, vd = sbet_velocity_ned(r["v_x"], r["v_y"], r["v_z"], r["wander"])
        return {
            "time": np.array(r["time"]),
            "lat": np.array(r["lat"]),
            "lon": np.array(r["lon"]),
            "height": np.array(r["height"]),
            "roll": np.array(r["roll"]),
            "pitch": np.array(r["pitch"]),
            # the raw fields first: a check of the records names the field as stored
            "platform_heading": np.array(r["platform_heading"]),
            "wander": np.array(r["wander"]),
            "v_x": np.array(r["v_x"]),
            "v_y": np.array(r["v_y"]),
            "v_z": np.array(r["v_z"]),
            "heading": sbet_true_heading(r["platform_heading"], r["wander"]),
            "v_north": vn,
            "v_east": ve,
            "v_down": vd,
        }

    return Trajectory(
        source=path,
        position_crs=PositionCRS.from_user(OUTPUT_CRS),
        n=len(records),
        _take=take,
        has_velocity=True,
        has_sigma=False,
        time=records["time"],
        _time_window=reader.time_window,
        kind="sbet",
    )


def write_sbet(path, columns: dict) -> None:
    """Write an SBET file from a dict of (n,) arrays named as :data:`SBET_FIELDS` (missing
    fields are written as 0). For tests and for exchanging simulated trajectories."""
    n = len(np.asarray(columns["time"]))
    out = np.zeros(n, dtype=SBET_DTYPE)
    for name in SBET_FIELDS:
        if name in columns:
            out[name] = np.asarray(columns[name], float)
    with atomic_writer(path, "wb") as fh:
        fh.write(out.tobytes())


# --------------------------------------------------------------------------------------
# CSV trajectories and events
# --------------------------------------------------------------------------------------


def _check_increasing(path, time, lines):
    bad = np.flatnonzero(np.diff(time) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise InputError(f"{path}: line {lines[k]}: time {seconds_text(time[k])} does not increase (previous {seconds_text(time[k - 1])}); a trajectory must be sorted by time")


def read_trajectory_csv(path, crs, angle_unit: str = "deg") -> Trajectory:
    """Read an ASCII/CSV trajectory by header names (see the module docstring)."""
    check_unit(angle_unit)
    pcrs = crs if isinstance(crs, PositionCRS) else PositionCRS.from_user(crs)
    table = read_table(path)
    cols = pcrs.position_columns
    require_columns(table, ("time", *cols, "roll", "pitch", "heading"), f"time, {', '.join(cols)} (positions in {pcrs.name}), roll, pitch, heading")
    time = number_column(table, "time")
    lines = [line for line, _ in table.rows]
    _check_increasing(table.path, time, lines)
    positions = [number_column(table, c) for c in cols]
    lat, lon, h = pcrs.geodetic_from_positions(*positions)
    data = {
        "time": time,
        "lat": np.asarray(lat, float),
        "lon": np.asarray(lon, float),
        "height": np.asarray(h, float),
        "roll": to_rad(number_column(table, "roll"), angle_unit),
        "pitch": to_rad(number_column(table, "pitch"), angle_unit),
        "heading": to_rad(number_column(table, "heading"), angle_unit),
    }
    bad = np.flatnonzero(~np.isfinite(data["lat"] + data["lon"] + data["height"]))
    if bad.size:
        raise InputError(f"{table.path}: line {lines[int(bad[0])]}: position cannot be converted from {pcrs.name}")
    vel = ("v_north", "v_east", "v_down")
    sig = ("sigma_roll", "sigma_pitch", "sigma_heading")
    for group, what in ((vel, "velocity"), (sig, "standard deviation")):
        present = [n for n in group if n in table.header]
        if present and len(present) != 3:
            missing = [n for n in group if n not in table.header]
            raise InputError(f"{table.path}: has {', '.join(present)} but not {', '.join(missing)} (give all three {what} columns or none)")
    has_velocity = vel[0] in table.header
    has_sigma = sig[0] in table.header
    if has_velocity:
        for n in vel:
            data[n] = number_column(table, n)
    if has_sigma:
        for n in sig:
            values = number_column(table, n)
            bad = np.flatnonzero(values < 0)  # 0 is allowed here (exports write it while the INS aligns); not at an event
            if bad.size:
                raise InputError(f"{table.path}: line {lines[int(bad[0])]}: column {n!r}: a standard deviation must be >= 0")
            data[n] = to_rad(values, angle_unit)
    on_wgs84 = abs(pcrs.ellipsoid.a - WGS84.a) < 1e-6 and abs(pcrs.ellipsoid.rf - WGS84.rf) < 1e-9
    out_crs = PositionCRS.from_user(OUTPUT_CRS) if on_wgs84 else pcrs

    def take(index):
        return {k: v[index] for k, v in data.items()}

    return Trajectory(source=table.path, position_crs=out_crs, n=len(time), _take=take, has_velocity=has_velocity, has_sigma=has_sigma, time=time)


def read_events_csv(path):
    """Read an events file ``id, time`` -> (ids tuple, times (N,) [s])."""
    table = read_table(path)
    require_columns(table, ("id", "time"), "id, time")
    return id_column(table), number_column(table, "time")


def trajectory_format(path, fmt: str | None = None) -> str:
    """``fmt`` if given, else the format the file name says: ``.out``/``.sbet`` -> sbet,
    ``.csv``/``.txt`` -> csv; an InputError otherwise."""
    if fmt is not None:
        return fmt
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    fmt = {".out": "sbet", ".sbet": "sbet", ".csv": "csv", ".txt": "csv"}.get(ext)
    if fmt is None:
        raise InputError(f"{path}: cannot tell the trajectory format from the extension {ext!r}; give --format sbet or --format csv")
    return fmt


def read_trajectory(path, fmt: str | None = None, crs=None, angle_unit: str = "deg") -> Trajectory:
    """Read a trajectory as ``fmt`` (``sbet`` or ``csv``; default from the file name, see
    :func:`trajectory_format`). ``crs`` and ``angle_unit`` apply to a CSV trajectory."""
    path = os.fspath(path)
    fmt = trajectory_format(path, fmt)
    if fmt == "sbet":
        return read_sbet(path)
    if fmt == "csv":
        if crs is None:
            raise InputError(f"{path}: a CSV trajectory needs --crs (the CRS of its position columns)")
        return read_trajectory_csv(path, crs, angle_unit)
    raise InputError(f"unknown trajectory format {fmt!r}; expected sbet or csv")


# --------------------------------------------------------------------------------------
# Interpolation
# --------------------------------------------------------------------------------------


def quat_wxyz_from_matrix(rotation) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3) (Shepperd's method)."""
    r = np.asarray(rotation, float)
    shape = r.shape[:-2]
    r = r.reshape(-1, 3, 3)
    tr = np.trace(r, axis1=-2, axis2=-1)
    diag = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=-1)
    k = np.argmax(diag, axis=-1)
    q = np.empty((r.shape[0], 4))
    for case in range(4):
        m = k == case
        if not np.any(m):
            continue
        a = r[m]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack([s / 4, (a[:, 2, 1] - a[:, 1, 2]) / s, (a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 1, 0] - a[:, 0, 1]) / s], -1)
        elif case == 1:
            s = 2.0 * np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2])
            q[m] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / s, s / 4, (a[:, 0, 1] + a[:, 1, 0]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s], -1)
        elif case == 2:
            s = 2.0 * np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2])
            q[m] = np.stack([(a[:, 0, 2] - a[:, 2, 0]) / s, (a[:, 0, 1] + a[:, 1, 0]) / s, s / 4, (a[:, 1, 2] + a[:, 2, 1]) / s], -1)
        else:
            s = 2.0 * np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1])
            q[m] = np.stack([(a[:, 1, 0] - a[:, 0, 1]) / s, (a[:, 0, 2] + a[:, 2, 0]) / s, (a[:, 1, 2] + a[:, 2, 1]) / s, s / 4], -1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(shape + (4,))


def matrix_from_quat_wxyz(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (w, x, y, z)."""
    q = np.asarray(q, float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def slerp_wxyz(q0, q1, u) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (..., 4) at fractions u (...) in [0, 1]
    along the shorter arc."""
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    u = np.asarray(u, float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    a = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    b = np.where(small, u, np.sin(u * theta) / safe)
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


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


def _fixed(x: float, decimals: int) -> str:
    """``x`` with a fixed number of decimals, never ``-0.000...`` (a negative number that
    rounds to zero is written as 0)."""
    text = f"{x:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _not_sbet_hint(trajectory: Trajectory) -> str:
    return " (a damaged SBET file, or not an SBET file)" if trajectory.kind == "sbet" else ""


#: largest |ellipsoidal height| of a trajectory epoch [m]: aircraft fly below 20 km; beyond
#: 100 km the numbers are a damaged file (and geodetic <-> ECEF loses its meaning)
MAX_HEIGHT_M = 100e3


def _check_epochs(trajectory: Trajectory, index, epochs: dict, ids=None) -> None:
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
            raise InputError(
                f"{trajectory.source}: epoch {int(index[j])}: {key} {float(values[j]):.6g} {what}{near}{_not_sbet_hint(trajectory)}"
            )


def _brackets(trajectory: Trajectory, ids, t, max_gap: float):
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
    both = trajectory.take(np.concatenate([k, k + 1]))
    _check_epochs(trajectory, np.concatenate([k, k + 1]), both, ids)
    t0, t1 = both["time"][: len(k)], both["time"][len(k) :]
    hint = _not_sbet_hint(trajectory)
    for j, pid in enumerate(ids):
        if not (t1[j] > t0[j]):
            raise InputError(f"{trajectory.source}: time does not increase at epoch {int(k[j])} (next to event {pid!r}); a trajectory must be sorted by time{hint}")
        if not (t0[j] <= t[j] <= t1[j]):
            raise InputError(f"{trajectory.source}: time is not sorted around epoch {int(k[j])} (next to event {pid!r}){hint}")
        if t1[j] - t0[j] > max_gap:
            raise InputError(
                f"event {pid!r}: exposure time {seconds_text(t[j])} s falls in a gap of {float(t1[j] - t0[j]):.6g} s of the trajectory "
                f"{trajectory.source} ({seconds_text(t0[j])} .. {seconds_text(t1[j])} s), longer than the largest allowed gap {float(max_gap):g} s"
            )
    m = len(k)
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


def _check_wander_sign(trajectory: Trajectory, ids, k, a: dict, b: dict, chord) -> None:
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


def interpolate(
    trajectory: Trajectory,
    ids,
    event_times,
    latency: float = 0.0,
    max_gap: float = DEFAULT_MAX_GAP,
    position_method: str = "auto",
) -> InsRecords:
    """INS records at exposure events: see the module docstring.

    ``ids`` (N,) and ``event_times`` (N,) [s]; exposure time = event time + ``latency``
    [s]; ``position_method``: ``auto`` (Hermite when the trajectory has velocities, else
    linear), ``linear`` or ``hermite``. Raises :class:`~dgeo_graph.io.InputError` naming the
    event for events outside the trajectory or in a gap longer than ``max_gap`` [s].
    """
    if position_method not in POSITION_METHODS:
        raise ValueError(f"unknown position_method {position_method!r}; expected one of {', '.join(POSITION_METHODS)}")
    ids = tuple(str(i) for i in ids)
    latency, max_gap = float(latency), float(max_gap)
    if not np.isfinite(latency):
        raise InputError(f"latency must be a finite number of seconds, got {latency!r}")
    if not (max_gap > 0 and np.isfinite(max_gap)):
        raise InputError(f"the largest allowed gap must be a positive number of seconds, got {max_gap!r}")
    t = np.asarray(event_times, dtype=float).reshape(-1) + latency
    if len(ids) != t.size:
        raise ValueError("ids and event_times differ in length")
    if t.size == 0:
        raise InputError("no events to interpolate")
    hermite = position_method == "hermite" or (position_method == "auto" and trajectory.has_velocity)
    if hermite and not trajectory.has_velocity:
        raise InputError(f"{trajectory.source}: Hermite interpolation needs velocities (v_north, v_east, v_down)")
    k, a, b = _brackets(trajectory, ids, t, max_gap)
    dt = b["time"] - a["time"]
    u = (t - a["time"]) / dt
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

    ecef_from_body_0 = np.swapaxes(nav_from_ecef(a["lat"], a["lon"]), -1, -2) @ nav_from_body(a["roll"], a["pitch"], a["heading"])
    ecef_from_body_1 = np.swapaxes(nav_from_ecef(b["lat"], b["lon"]), -1, -2) @ nav_from_body(b["roll"], b["pitch"], b["heading"])
    q = slerp_wxyz(quat_wxyz_from_matrix(ecef_from_body_0), quat_wxyz_from_matrix(ecef_from_body_1), u)
    c_bn = nav_from_ecef(lat, lon) @ matrix_from_quat_wxyz(q)
    roll, pitch, heading = roll_pitch_heading_from_nav_from_body(c_bn)

    sigma = None
    if trajectory.has_sigma:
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


def ins_from_trajectory(trajectory_path, events_path, fmt=None, crs=None, angle_unit: str = "deg", latency: float = 0.0, max_gap: float | None = None) -> InsRecords:
    """Read a trajectory and an events file and interpolate (the ``--trajectory --events`` path)."""
    traj = read_trajectory(trajectory_path, fmt, crs, angle_unit)
    ids, times = read_events_csv(events_path)
    ins = interpolate(traj, ids, times, latency or 0.0, DEFAULT_MAX_GAP if max_gap is None else max_gap)
    return dataclasses.replace(ins, source=f"{os.fspath(trajectory_path)} at {os.fspath(events_path)}")


#: the standard-deviation columns write_ins_csv adds when the records have sigmas (the
#: names :func:`dgeo_graph.io.read_ins_csv` reads, in the file's angle unit: degrees)
SIGMA_COLUMNS = ("sigma_roll", "sigma_pitch", "sigma_heading")


def ins_csv_columns(ins: InsRecords) -> tuple:
    """The header write_ins_csv writes for ``ins``."""
    return ("id", "time", *ins.position_crs.position_columns, "roll", "pitch", "heading", *(SIGMA_COLUMNS if ins.sigma is not None else ()))


def write_ins_csv(path, ins: InsRecords) -> None:
    """Write the per-photo INS file that ``convert``/``calibrate`` read.

    Columns ``id, time``, the position columns of ``ins.position_crs`` (``lat, lon, height``
    [deg, deg, m] for EPSG:4979), ``roll, pitch, heading`` [deg] and, when ``ins.sigma`` is
    given (a CSV trajectory with sigma columns), ``sigma_roll, sigma_pitch, sigma_heading``
    [deg] (interpolated linearly between the epochs), so that a calibration from the file
    uses the same per-photo sigmas as one straight from the trajectory. Angles and
    geographic coordinates carry 12 decimals of a degree (1.7e-14 rad, far below 1e-9 rad),
    lengths and times 1e-6 m and 1e-9 s, sigmas 12 significant digits; a value that rounds
    to zero is written ``0.000...``, never ``-0.000...``. Written atomically.
    """
    angles = from_rad(np.stack([ins.roll, ins.pitch, ins.heading], -1), "deg")
    sigmas = from_rad(np.asarray(ins.sigma, float), "deg") if ins.sigma is not None else np.empty((len(ins), 0))
    time = ins.time if ins.time is not None else np.full(len(ins), np.nan)
    geographic = ins.position_crs.kind == "geographic"
    with atomic_writer(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(ins_csv_columns(ins))
        for pid, tt, p, ang, sig in zip(ins.ids, time, ins.positions, angles, sigmas):
            pos = (_fixed(p[0], 12), _fixed(p[1], 12), _fixed(p[2], 6)) if geographic else tuple(_fixed(v, 6) for v in p)
            w.writerow((pid, _fixed(tt, 9), *pos, *(_fixed(v, 12) for v in ang), *(f"{v:.12g}" for v in sig)))
