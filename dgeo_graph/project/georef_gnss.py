"""``dgeo georef --calibration BUNDLE.json``: the bundle's time offset and, with setting
'apply_gnss_bias', its GNSS shifts and drifts per strip applied to the INS/GNSS records of the
photos (issue 20; the corrected record of :mod:`dgeo_graph.project.gnss_corrections`).

**The time offset** Δt (BUNDLE.json ``latency_s``: the exposure's GNSS/INS time is its stamped
time + Δt) is applied wherever the calibration has one:

* records interpolated from a trajectory at events (setting 'trajectory'): rigorously, the
  trajectory is interpolated at event time + setting 'latency' + Δt;
* per-photo INS records: to first order, as the bundle models it, the position moved by v·Δt
  and the attitude turned by Exp(ω·Δt), v and ω from the same source as the bundle's
  (:func:`~dgeo_graph.project.gnss_ins.record_motion`: the INS file's ``v_north, v_east,
  v_down`` and ``rate_x, rate_y, rate_z`` columns, else differenced from the neighbouring
  records in time within a strip); without rate columns or times the attitudes are not moved,
  as in the bundle.

**The GNSS bias** (setting 'apply_gnss_bias'; BUNDLE.json ``gnss_bias``) is subtracted per
strip: s_k + d_k·(t_i − t̄_k), east, north, up of the bundle's tangent plane (at its
``settings.origin_geodetic_deg``) turned into this block's (the axes of two origins 50 km
apart differ by 0.45°: 2 mm on a 0.3 m shift). A photo is in the strip
whose ``photo_ids`` list it; otherwise in the strip of the INS file's ``strip`` column (by
name), else in the strip of the bundle's photos that the found strip (the time-gap and turn
rule) holds. A photo that matches no strip, or a found strip holding photos of two, is a
one-line error naming it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dgeo_graph.errors import DataError, InputError
from dgeo_graph.project.gnss_corrections import angles_of, body_from_object_of, correct_records

__all__ = ["georef_block", "check_gnss_bias", "apply_gnss_ins", "strips_of_calibration"]


def _from_trajectory(settings) -> bool:
    return settings.trajectory is not None or settings.events is not None


def check_gnss_bias(settings, cal) -> None:
    """Setting 'apply_gnss_bias' needs the calibration's ``gnss_bias`` (checked before any work)."""
    if settings.apply_gnss_bias and cal.gnss_bias is None:
        raise InputError(
            f"{cal.path}: no key 'gnss_bias' (the bundle estimated no GNSS shift): setting 'apply_gnss_bias' has nothing to apply",
            file=cal.path,
            key="apply_gnss_bias",
        )


def georef_block(settings, cal):
    """The block of ``settings`` (:func:`~dgeo_graph.project.block.read_block`); with records
    interpolated from a trajectory and a calibration with a time offset, interpolated at event
    time + setting 'latency' + Δt (the block keeps the user's settings)."""
    from dgeo_graph.project.block import read_block

    if cal.latency_s is None or not _from_trajectory(settings):
        return read_block(settings)
    block = read_block(dataclasses.replace(settings, latency=(settings.latency or 0.0) + cal.latency_s))
    return dataclasses.replace(block, settings=settings)


def _motion(settings, block, eo, cal) -> tuple:
    """(velocity (N, 3) object frame [m/s], rate (N, 3) [rad/s] or None, the words of whence)
    of the per-photo records: the bundle's own source (:func:`~dgeo_graph.project.gnss_ins.record_motion`:
    the INS file's velocity and rate columns, else differenced in time)."""
    from dgeo_graph.project.gnss_ins import record_motion, strips_of

    ins = block.ins
    try:
        velocity, rate, words = record_motion(block, eo, strips_of(block)[0])
    except DataError:
        raise InputError(
            f"{cal.path}: key 'latency_s': the INS records' velocities cannot be differenced (a strip of one record, or repeated times "
            f"in {ins.source}); give v_north, v_east, v_down columns",
            file=cal.path,
            key="calibration",
        ) from None
    if velocity is None:
        raise InputError(
            f"{cal.path}: key 'latency_s' = {cal.latency_s:g} s: applying the time offset to per-photo INS records needs their velocity: "
            f"v_north, v_east, v_down columns or a time column in {ins.source}",
            file=cal.path,
            key="calibration",
        )
    return velocity, rate, words


def strips_of_calibration(settings, block, cal) -> tuple:
    """(index (N,) into ``cal.gnss_bias`` of each photo, the words saying how they matched)
    (module docstring)."""
    from dgeo_graph.io.observations import read_strip_column
    from dgeo_graph.project.gnss_ins import ins_csv, strips_of

    entries, ids = cal.gnss_bias, [str(i) for i in block.ins.ids]
    if len(entries) == 1 and entries[0].strip == "block":
        return np.zeros(len(ids), dtype=np.int64), "one shift for the block"
    by_id = {pid: k for k, e in enumerate(entries) for pid in (e.photo_ids or ())}
    out = np.array([by_id.get(i, -1) for i in ids], dtype=np.int64)
    rest = np.flatnonzero(out < 0)
    words = f"{len(ids) - len(rest)} photo(s) by id"
    if not rest.size:
        return out, words
    path = None if _from_trajectory(settings) else ins_csv(block)
    column = read_strip_column(path) if path is not None else None
    if column is not None:
        names = {e.strip: k for k, e in enumerate(entries)}
        for i in rest:
            name = column.get(ids[i])
            if name not in names:
                raise InputError(
                    f"{path}: photo {ids[i]!r} is in strip {name!r}, which {cal.path}'s key 'gnss_bias' does not have (strips {', '.join(names)})",
                    file=path,
                    column="strip",
                )
            out[i] = names[name]
        return out, words + f", {len(rest)} by the INS file's strip column"
    found, _, rule = strips_of(block)
    for s in np.unique(found[rest]):
        known = sorted({int(k) for k in out[(found == s) & (out >= 0)]})
        first = ids[int(rest[found[rest] == s][0])]
        if len(known) != 1:
            why = (
                "none of the photos of its strip is in the key's photo_ids"
                if not known
                else f"its strip holds photos of strips {', '.join(entries[k].strip for k in known)}"
            )
            raise InputError(
                f"{cal.path}: key 'gnss_bias': photo {first!r} cannot be matched to a strip ({why}; strips found by the rule: {rule}); "
                "give the INS file a strip column",
                file=cal.path,
                key="gnss_bias",
            )
        out[rest[found[rest] == s]] = known[0]
    return out, words + f", {len(rest)} by the strips found ({rule})"


def _axes(cal, block) -> tuple:
    """(object_from_bundle (3, 3): the bundle's tangent-plane axes (at BUNDLE.json's
    ``settings.origin_geodetic_deg``) turned into this block's, the words saying so)."""
    from dgeo_graph.geometry.frames import TangentFrame

    origin = cal.settings.get("origin_geodetic_deg")
    try:
        lat, lon = (float(v) for v in origin[:2])
    except (TypeError, ValueError):
        lat = lon = float("nan")
    if not (np.isfinite(lat) and np.isfinite(lon)):
        return np.eye(3), "east, north, up of this block's tangent plane (the calibration states no origin_geodetic_deg)"
    bundle = TangentFrame(np.radians(lat), np.radians(lon), 0.0, block.frame.ellipsoid)
    object_from_bundle = block.frame.object_from_ecef @ bundle.object_from_ecef.T
    angle = float(np.degrees(np.arccos(np.clip((np.trace(object_from_bundle) - 1.0) / 2.0, -1.0, 1.0))))
    return object_from_bundle, f"east, north, up of the bundle's tangent plane (lat {lat:.6f}, lon {lon:.6f} deg), turned by {angle:.3g} deg into this block's"


def _bias(settings, block, cal) -> tuple:
    """(the bias (N, 3) [m] of each photo, GEOREF.json's ``gnss_bias`` dict)."""
    strip, words = strips_of_calibration(settings, block, cal)
    entries = cal.gnss_bias
    object_from_bundle, axes = _axes(cal, block)
    shift = (np.array([e.shift_m for e in entries], float) @ object_from_bundle.T)[strip]
    if any(e.drift_m_per_s is not None for e in entries):
        if block.ins.time is None:
            raise InputError(
                f"{cal.path}: key 'gnss_bias' has drifts: applying them needs the exposure times (a time column in {block.ins.source})",
                file=cal.path,
                key="gnss_bias",
            )
        drift = np.array([np.zeros(3) if e.drift_m_per_s is None else e.drift_m_per_s for e in entries], float) @ object_from_bundle.T
        t_ref = np.array([0.0 if e.time_reference_s is None else e.time_reference_s for e in entries], float)
        # the stamped times (a trajectory's records carry event + latency + Δt: the bundle's t̄ is of stamped times)
        time = np.asarray(block.ins.time, float) - (cal.latency_s if cal.latency_s is not None and _from_trajectory(settings) else 0.0)
        shift = shift + drift[strip] * (time - t_ref[strip])[:, None]
    counts = np.bincount(strip, minlength=len(entries))
    applied = {
        "applied": True,
        "matched": words,
        "axes": axes,
        "strips": [
            {
                "strip": e.strip,
                "photos": int(counts[k]),
                "shift_m": [float(v) for v in e.shift_m],
                "drift_m_per_s": None if e.drift_m_per_s is None else [float(v) for v in e.drift_m_per_s],
            }
            for k, e in enumerate(entries)
        ],
    }
    return shift, applied


def apply_gnss_ins(settings, block, cal, eo) -> tuple:
    """(the EO with the calibration's time offset and, with setting 'apply_gnss_bias', GNSS
    bias applied; GEOREF.json's ``calibration`` keys ``time_offset`` (and ``gnss_bias``); the
    summary's lines) (module docstring)."""
    extra, lines = {}, []
    dt = cal.latency_s
    if dt is None:
        extra["time_offset"] = {"applied": False, "latency_s": None, "how": f"none: {cal.path} has no latency_s (no time offset was estimated)"}
        lines.append(f"time offset: none in {cal.path} (no latency_s), none applied")
    elif _from_trajectory(settings):
        how = f"the trajectory interpolated at event time + latency ({settings.latency or 0.0:g} s) + the time offset"
        extra["time_offset"] = {"applied": True, "latency_s": dt, "latency_std_s": cal.latency_std_s, "how": how}
        lines.append(f"time offset {1e3 * dt:+.3f} ms of {cal.path} applied: {how}")
    velocity = rate = None
    if dt is not None and not _from_trajectory(settings):
        velocity, rate, words = _motion(settings, block, eo, cal)
        how = "first order: positions + v·Δt, " + ("attitudes turned by the angular rate·Δt" if rate is not None else "attitudes not moved") + f" ({words})"
        extra["time_offset"] = {"applied": True, "latency_s": dt, "latency_std_s": cal.latency_std_s, "how": how}
        lines.append(f"time offset {1e3 * dt:+.3f} ms of {cal.path} applied to the INS records: {how}")
    bias = None
    if settings.apply_gnss_bias:
        bias, extra["gnss_bias"] = _bias(settings, block, cal)
        lines.append(f"GNSS bias of {cal.path} applied: {len(cal.gnss_bias)} strip(s), matched {extra['gnss_bias']['matched']}")
    elif cal.gnss_bias is not None:
        extra["gnss_bias"] = {"applied": False, "how": "not asked for (setting 'apply_gnss_bias')"}
        lines.append(f"GNSS bias of {cal.path} ({len(cal.gnss_bias)} strip(s)) not applied (setting 'apply_gnss_bias' not given)")
    if bias is None and velocity is None:
        return eo, extra, lines
    body = body_from_object_of(eo.object_from_nav, eo.roll, eo.pitch, eo.heading)
    x, r, _ = correct_records(eo.reference_object, body, bias, velocity, rate, None if velocity is None else dt)
    roll, pitch, heading = angles_of(eo.object_from_nav, r, eo.heading)
    return dataclasses.replace(eo, reference_object=x, roll=roll, pitch=pitch, heading=heading), extra, lines
