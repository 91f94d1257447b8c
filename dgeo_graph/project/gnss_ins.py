"""The GNSS/INS parameters of a block's bundle (issue 20): the GNSS shift and drift per strip
(setting 'gnss_bias') and the time offset (setting 'estimate' ``latency``), with what they
need from the block's INS file: its strips and the trajectory's motion at each exposure.

Strips: the INS file's ``strip`` column, else found from the time gaps and heading changes
(:func:`~dgeo_graph.estimate.bundle.gnss_bias.strips_from_trajectory`). Motion: the INS
file's ``v_north, v_east, v_down`` (or ``velocity_*``) columns [m/s], else the positions
differenced from the neighbouring records in time within each strip. The angular rates: the
INS file's ``rate_x, rate_y, rate_z`` columns (the body-frame rate ω_b in the file's angle
unit per second, :mod:`~dgeo_graph.io.observations`), turned into the left tangent of
body_from_object that :mod:`~dgeo_graph.estimate.bundle.latency` uses: ω = −ω_b (the body
axes are the ones the rotation acts on from the left: body_from_object(t + Δt) =
Exp(−ω_b·Δt)·body_from_object(t); the local level's own turn, earth rate and transport rate,
below 1e-4 rad/s, is left out); else differenced from the attitudes where the records have
times, else the attitude rows are not moved. Differencing per-photo records 2-3 s apart is
no measure of turbulence's rates (their periods are seconds): give the rate columns. Where the
records were interpolated from a trajectory (settings 'trajectory', 'events'), the velocity and
the rate come from it at each exposure: an SBET's velocity and body angular rate fields, a CSV
trajectory's velocity columns and its attitudes differenced between the epochs around the
exposure (:mod:`~dgeo_graph.io.trajectory_motion`).

A block of several cameras (setting 'cameras') has one GNSS/INS record per exposure, shared by
its photos: the strips are found from the exposures and the motion differenced between them
(a photo takes its exposure's), and the bundle checks that the photos of one exposure agree
(:func:`~dgeo_graph.estimate.bundle.gnss_bias.check_exposures`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.project import inputs

__all__ = ["GnssInsParameters", "gnss_ins_parameters", "ins_csv", "record_motion", "strips_of", "exposures"]


@dataclass(frozen=True)
class GnssInsParameters:
    """``bias`` (a GnssBias or None), ``strips`` (how many strips and whence, or None),
    ``latency`` (a Latency or None)."""

    bias: object | None = None
    strips: str | None = None
    latency: object | None = None


def ins_csv(block):
    """The block's INS file where it is a CSV (its strip, velocity and rate columns), else None."""
    s = block.settings
    return s.ins if s.ins is not None and inputs.ins_format_of(s) == "csv" else None


def exposures(block) -> tuple:
    """(exposure of each photo (N,), first photo of each exposure (E,)) of a block of several
    cameras (setting 'cameras': the photos of one exposure share its GNSS/INS record), or of
    one photo per exposure."""
    n = len(block.ins)
    if block.cameras is None or block.photo_exposure is None:
        return np.arange(n), np.arange(n)
    exposure = np.asarray(block.photo_exposure, dtype=np.int64)
    first = np.zeros(int(exposure.max()) + 1 if n else 0, dtype=np.int64)
    first[exposure[::-1]] = np.arange(n)[::-1]
    return exposure, first


def strips_of(block) -> tuple:
    """(strip index (N,), strip ids, the words saying how many and whence) of the block's photos;
    with several cameras found from the exposures (one record each) and the same for every
    photo of an exposure (a strip column that differs within one is an InputError naming it)."""
    from dgeo_graph.estimate.bundle.gnss_bias import GAP_FACTOR, TURN_DEG, strips_from_trajectory
    from dgeo_graph.io.observations import read_strip_column

    ins, path = block.ins, ins_csv(block)
    exposure, first = exposures(block)
    column = read_strip_column(path) if path is not None else None
    if column is not None:
        missing = [str(i) for i in ins.ids if str(i) not in column]
        if missing:
            raise InputError(f"{path}: column 'strip': no strip for photo {missing[0]!r}", file=path, column="strip")
        names = [column[str(i)] for i in ins.ids]
        for k, name in enumerate(names):
            if name != names[first[exposure[k]]]:
                raise InputError(
                    f"{path}: column 'strip': photos {ins.ids[first[exposure[k]]]!r} and {ins.ids[k]!r} of exposure "
                    f"{block.exposure_ids[exposure[k]]} are in strips {names[first[exposure[k]]]!r} and {name!r}; the photos of one exposure "
                    "share its GNSS/INS record and its strip",
                    file=path,
                    column="strip",
                )
        ids = tuple(dict.fromkeys(names))
        where = {n: k for k, n in enumerate(ids)}
        return np.array([where[n] for n in names], dtype=np.int64), ids, f"{len(ids)} strip(s) from the INS file's strip column"
    time = None if ins.time is None else np.asarray(ins.time, float)
    strip = strips_from_trajectory(None if time is None else time[first], np.asarray(ins.heading, float)[first])[exposure]
    ids = tuple(str(k + 1) for k in range(int(strip.max()) + 1 if len(strip) else 0))
    rule = f"a time gap over {GAP_FACTOR:g}x the median interval or a turn over {TURN_DEG:g} deg starts a strip"
    return strip, ids, f"{len(ids)} strip(s) from the {'times and ' if time is not None else ''}headings ({rule})"


def _latency(block, problem, strip):
    """The :class:`~dgeo_graph.estimate.bundle.latency.Latency` of the block (module docstring)."""
    from dgeo_graph.estimate.bundle.latency import Latency

    ins = block.ins
    if block.has_ins is not None and not np.all(block.has_ins):
        raise InputError("setting 'estimate' latency: every photo needs its INS record (the model has images without one)", key="estimate")
    time = None if ins.time is None else np.asarray(ins.time, float)
    if block.settings.trajectory is not None and time is not None:
        velocity, rate, source = _trajectory_motion(block.settings, time)
        return Latency(np.einsum("nij,nj->ni", np.asarray(problem.object_from_nav, float), velocity), -rate, source)
    velocity, rate, words = record_motion(block, problem, strip)
    if velocity is None:
        raise InputError(
            "setting 'estimate' latency needs the trajectory's velocity at each photo: v_north, v_east, v_down columns in the INS file, "
            "or a time column to difference the positions",
            key="estimate",
        )
    return Latency(velocity, rate, words)


def record_motion(block, records, strip) -> tuple:
    """(velocity (N, 3) object frame [m/s] or None, rate (N, 3) [rad/s] or None, the words of
    whence) of the per-photo INS ``records`` (anything with ``object_from_nav``,
    ``reference_object``, ``roll``, ``pitch``, ``heading`` per photo: the bundle's problem,
    georef's EO): the INS file's ``v_*`` and ``rate_*`` columns, what they do not give differenced
    from the records in time (within each ``strip``). The one source of the motion for the
    bundle's time offset and for georef applying it."""
    from dgeo_graph.estimate.bundle.latency import motion_from_records
    from dgeo_graph.io.observations import read_rate_columns, read_velocity_columns

    ins, path = block.ins, ins_csv(block)
    time = None if ins.time is None else np.asarray(ins.time, float)
    read = read_velocity_columns(path) if path is not None else None
    rates = read_rate_columns(path, block.settings.ins_angle_unit) if path is not None else None
    velocity = rate = None
    words = ["no angular rates (no times)", "no velocities"]
    if time is not None and (read is None or rates is None):  # difference what the columns do not give (per exposure)
        exposure, first = exposures(block)
        body = np.swapaxes(np.asarray(records.object_from_nav, float)[first] @ _nav_from_body(records, first), 1, 2)
        velocity, rate = motion_from_records(time[first], np.asarray(records.reference_object, float)[first], body, np.asarray(strip)[first])
        velocity, rate = velocity[exposure], rate[exposure]
        words = ["angular rates differenced from the neighbouring records in time", "velocities differenced from the neighbouring records in time"]
    if read is not None:
        ned = _per_photo(read[0], ins.ids, path, "velocity")
        velocity = np.einsum("nij,nj->ni", np.asarray(records.object_from_nav, float), ned)
        words[1] = f"velocities from the INS file's {', '.join(read[1])} columns"
    if rates is not None:
        rate = -_per_photo(rates, ins.ids, path, "angular rate")  # the left tangent: minus the body-frame rate
        words[0] = "angular rates from the INS file's rate_x, rate_y, rate_z columns (body frame)"
    return velocity, rate, f"{words[1]}, {words[0]}"


def _trajectory_motion(settings, time):
    """(velocity NED (N, 3), body-frame rate (N, 3), words) of setting 'trajectory' at ``time``."""
    from dgeo_graph.io.files import position_crs_from_user
    from dgeo_graph.io.trajectory_motion import motion_at

    crs = position_crs_from_user(settings.crs) if settings.crs else None
    return motion_at(settings.trajectory, time, inputs.trajectory_kind(settings), crs, settings.ins_angle_unit)


def _per_photo(by_id, ids, path, what):
    """(N, 3) of ``by_id`` in the order of ``ids``; a photo without a row is an InputError."""
    missing = [str(i) for i in ids if str(i) not in by_id]
    if missing:
        raise InputError(f"{path}: no {what} for photo {missing[0]!r}", file=path)
    return np.array([by_id[str(i)] for i in ids], float)


def _nav_from_body(problem, rows):
    from dgeo_graph.geometry.rotations import nav_from_body

    return nav_from_body(np.asarray(problem.roll)[rows], np.asarray(problem.pitch)[rows], np.asarray(problem.heading)[rows])


def gnss_ins_parameters(block, problem) -> GnssInsParameters:
    """The GNSS bias (setting 'gnss_bias' not ``none``) and the time offset (``latency`` in
    setting 'estimate') of ``block``'s bundle ``problem`` (its measured positions and attitudes)."""
    from dgeo_graph.estimate.bundle.gnss_bias import GnssBias

    s = block.settings
    want_latency = "latency" in s.estimate
    if s.gnss_bias == "none" and not want_latency:
        return GnssInsParameters()
    strip, ids, words = strips_of(block)
    bias = None
    if s.gnss_bias != "none":
        if s.gnss_bias == "strip-drift" and block.ins.time is None:
            raise InputError("setting 'gnss_bias' strip-drift needs the exposure times: a time column in the INS file", key="gnss_bias")
        bias = GnssBias(s.gnss_bias, strip, ids, time=None if block.ins.time is None else np.asarray(block.ins.time, float))
    return GnssInsParameters(bias, words if bias is not None else None, _latency(block, problem, strip) if want_latency else None)
