"""A block's control and check points on the datum of its GNSS/INS positions, and what the
result files say of the height systems (docs/heights.md).

Each row of the points file is in its own CRS (the file's ``crs`` column), else in setting
'points_crs', else in setting 'crs' (the positions' CRS). Its heights are ellipsoidal, or
gravity-related through a compound CRS's vertical part (``EPSG:25832+5773``: ETRS89 / UTM
32N + EGM96 height), which PROJ turns into ellipsoidal heights with the geoid grid, or
orthometric with a geoid undulation N given (the file's ``geoid_undulation`` column, else
setting 'geoid_undulation'): h = H + N, N the geoid's height above the ellipsoid of the
row's CRS. PROJ then takes every row to latitude, longitude and ellipsoidal height on the
positions' datum (a datum shift where the datums differ, stated in a warning), the frame
the adjustment runs in. Contradicting sources (a ``crs`` column and another setting
'points_crs', a ``geoid_undulation`` column and the setting, an undulation on a CRS that has
gravity-related heights already) are refused. A block whose points sit a geoid undulation
above or below the direct georeferencing of their rays is made suspect, the mix-up named
(:func:`with_height_check`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dgeo_graph.errors import GeodesyError, InputError

__all__ = ["read_block_points", "positions_heights_json", "heights_json", "geoid_undulation_at", "height_mixup_reason", "with_height_check"]


def _crs_setting(text: str, key: str):
    from dgeo_graph.geometry.crs import PositionCRS

    try:
        return PositionCRS.from_user(text)
    except GeodesyError as exc:
        raise InputError(f"{key}: {exc}", key=key) from None


def _undulation(settings, points) -> tuple:
    """(N per row [m] or None, where N comes from) of the points file and the settings."""
    from dgeo_graph.io.observations import check_undulation

    if points.undulation is not None:
        if settings.geoid_undulation is not None:
            raise InputError(
                f"{points.source}: has a column 'geoid_undulation' and setting 'geoid_undulation' = {settings.geoid_undulation:g} m is given; give one of them",
                key="geoid_undulation",
            )
        return points.undulation, "column 'geoid_undulation'"
    if settings.geoid_undulation is None:
        return None, None
    check_undulation(settings.geoid_undulation, lambda k: "geoid_undulation", key="geoid_undulation")
    return np.full(len(points), float(settings.geoid_undulation)), "setting 'geoid_undulation'"


def _groups(points) -> list:
    """[(PositionCRS, row indices)] of the points, in the order of their first rows."""
    if points.row_crs is None:
        return [(points.position_crs, np.arange(len(points)))]
    first = {}
    for k, pcrs in enumerate(points.row_crs):
        first.setdefault(id(pcrs), (pcrs, []))[1].append(k)
    return [(pcrs, np.asarray(rows, dtype=int)) for pcrs, rows in first.values()]


def _check_column_against_setting(settings, points) -> None:
    if settings.points_crs is None or points.row_crs is None:
        return
    stated = _crs_setting(settings.points_crs, "points_crs")
    for pcrs, rows in _groups(points):
        if not pcrs.crs.equals(stated.crs):
            raise InputError(
                f"{points.source}: point {points.ids[rows[0]]!r}: column 'crs' is {pcrs.crs.to_string()} and setting 'points_crs' = "
                f"{settings.points_crs}; give the CRS once (the column, or the setting)",
                key="points_crs",
            )


def _geodetic_of_group(points, pcrs, rows, position_crs, undulation, source) -> tuple:
    """(lat, lon, h, transformation or None) of the rows ``rows`` in ``pcrs``."""
    pos = np.array(points.positions[rows], dtype=float)
    if undulation is not None:
        if pcrs.has_vertical:
            raise InputError(
                f"{points.source}: {source} makes the heights orthometric (h = H + N), and CRS {pcrs.crs.to_string()} ({pcrs.name}) "
                f"already has gravity-related heights ({pcrs.height_system}); give a geoid undulation with an ellipsoidal CRS, or the compound CRS alone",
                key="geoid_undulation",
            )
        if pcrs.kind == "geocentric":
            raise InputError(f"{points.source}: {source}: geocentric positions (x, y, z) have no height to apply it to", key="geoid_undulation")
        pos[:, 2] += undulation[rows]
    try:
        with np.errstate(all="ignore"):
            lat, lon, h, transformer = position_crs.geodetic_from_other(pcrs, pos[:, 0], pos[:, 1], pos[:, 2])
    except GeodesyError as exc:
        raise InputError(f"{points.source}: {exc}", file=points.source) from None
    bad = np.flatnonzero(~(np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h)))
    if bad.size:
        k = int(rows[bad[0]])
        raise InputError(
            f"{points.source}: point {points.ids[k]!r}: position {tuple(float(v) for v in points.positions[k])} cannot be converted "
            f"from {pcrs.name} to {position_crs.name} (outside the CRS's domain?)",
            file=points.source,
        )
    return np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h), transformer


def _group_json(pcrs, n, undulation, source, rows, transformer) -> dict:
    out = {"crs": pcrs.crs.to_string(), "points": int(n), "height_system": pcrs.height_system, "geoid": None, "datum_transformation": None}
    if pcrs.has_vertical and transformer is None:
        out["geoid"] = {"grids": pcrs.geoid_grids()}
    if transformer is not None:
        from dgeo_graph.geometry.grids import grids_used

        accuracy = float(transformer.accuracy) if transformer.accuracy is not None and transformer.accuracy >= 0 else None
        out["datum_transformation"] = {"description": transformer.description, "accuracy_m": accuracy}
        if pcrs.has_vertical:
            out["geoid"] = {"grids": grids_used(transformer)}
    if undulation is not None:
        values = undulation[rows]
        out["height_system"] = f"orthometric, h = H + N ({source})"
        out["geoid"] = {"undulation_m": [float(values.min()), float(values.max())], "source": source}
    return out


def read_block_points(settings, position_crs) -> tuple:
    """(PointRecords with ``geodetic`` on ``position_crs``'s datum, the ``points`` part of
    :func:`heights_json`, warnings) of setting 'points' (module docstring): one file or
    several, in any format of :mod:`dgeo_graph.io.formats` (setting 'points_format'; setting
    'check_codes' and setting 'point_sigma' for IGN's .app)."""
    from dgeo_graph.io.readers import read_point_files

    if settings.point_sigma is not None and not all(v >= 0 for v in settings.point_sigma):
        raise InputError(f"setting 'point_sigma': standard deviations must be >= 0, got {settings.point_sigma}", key="point_sigma")
    default = position_crs if settings.points_crs is None else _crs_setting(settings.points_crs, "points_crs")
    points = read_point_files(settings.points, default, settings.points_format, settings.check_codes, settings.point_sigma)
    _check_column_against_setting(settings, points)
    undulation, source = _undulation(settings, points)
    n = len(points)
    lat, lon, h = np.empty(n), np.empty(n), np.empty(n)
    parts, warnings = [], []
    for pcrs, rows in _groups(points):
        lat[rows], lon[rows], h[rows], transformer = _geodetic_of_group(points, pcrs, rows, position_crs, undulation, source)
        parts.append(_group_json(pcrs, rows.size, undulation, source, rows, transformer))
        if transformer is not None:
            acc = parts[-1]["datum_transformation"]["accuracy_m"]
            warnings.append(
                f"{points.source}: {rows.size} point(s) in {pcrs.crs.to_string()} ({pcrs.name}), on another datum than the positions' "
                f"{position_crs.crs.to_string()} ({position_crs.name}): transformed by PROJ's '{transformer.description}'"
                + (f" (accuracy {acc:g} m as PROJ states it)" if acc is not None else " (accuracy unknown)")
            )
    return dataclasses.replace(points, geodetic=(lat, lon, h)), parts, tuple(warnings)


def positions_heights_json(position_crs) -> dict:
    """What the result files say of the GNSS/INS positions' heights: CRS, height system and
    the geoid grids read to make them ellipsoidal (None for ellipsoidal heights)."""
    grids = position_crs.geoid_grids()
    return {"crs": position_crs.crs.to_string(), "height_system": position_crs.height_system, "geoid": {"grids": grids} if grids else None}


def heights_json(position_crs, points_parts) -> dict:
    """BUNDLE.json's and GEOREF.json's ``settings.heights``: ``positions``
    (:func:`positions_heights_json`), ``points`` (one entry per CRS of the points file, or
    None without one) and ``adjustment`` (the heights the adjustment runs in)."""
    horizontal = position_crs.crs.sub_crs_list[0] if position_crs.crs.is_compound else position_crs.crs
    return {
        "positions": positions_heights_json(position_crs),
        "points": points_parts,
        "adjustment": f"ellipsoidal heights on {horizontal.geodetic_crs.name} (tangent frame)",
    }


# --------------------------------------------------------------------------------------
# A height-system mix-up, diagnosed
# --------------------------------------------------------------------------------------

#: the points' heights are named as mixed up with the GNSS/INS heights when they differ from
#: direct georeferencing by the geoid undulation N within this share of |N| ...
MIXUP_SHARE = 0.25
#: ... where |N| is at least this [m] (a smaller N is lost in the noise of the check) ...
MIXUP_MIN_UNDULATION_M = 5.0
#: ... over at least this many points seen in two or more photos
MIXUP_MIN_POINTS = 3


def geoid_undulation_at(lat: float, lon: float) -> float | None:
    """EGM96's N [m] (the geoid's height above the WGS 84 ellipsoid) at lat, lon [rad], from
    PROJ's grid; None where the grid is not installed."""
    from dgeo_graph.geometry.crs import PositionCRS

    try:
        _, _, h = PositionCRS.from_user("EPSG:4326+5773").geodetic_from_positions(np.degrees(lat), np.degrees(lon), 0.0)
    except GeodesyError:
        return None
    n = float(np.asarray(h))
    return n if np.isfinite(n) else None


def height_mixup_reason(block, misalignment, lever_arm) -> str | None:
    """A verdict's reason when the block's control and check points sit a geoid undulation
    above or below the direct georeferencing of their rays (the INS/GNSS exterior
    orientation with ``misalignment`` [rad] and ``lever_arm`` [m]: tens of metres that no
    boresight or lever arm explains): one height system taken for the other. None when they
    agree, with fewer than :data:`MIXUP_MIN_POINTS` points, or without the EGM96 grid."""
    from dgeo_graph.estimate.intersection import intersect
    from dgeo_graph.georef.camera import ins_exterior_orientation

    pts, obs = block.points, block.observations
    if pts is None:
        return None
    eo = ins_exterior_orientation(block.ins, block.frame, block.convention, misalignment, lever_arm, block.mounting)
    rot, trans = eo.cam_from_world()
    known = {str(p): k for k, p in enumerate(pts.ids)}
    with_ins = np.all(np.isfinite(rot), axis=(1, 2)) & np.all(np.isfinite(trans), axis=1)
    observed, inverse = obs.point_index()
    sel = np.isin(observed, np.array(list(known), dtype=str))[inverse] & with_ins[block.obs_image]  # per point, not per observation
    if not sel.any():
        return None
    used = np.unique(inverse[sel])  # the selected points, in the sorted order of their ids
    names, pidx = observed[used], np.searchsorted(used, inverse[sel])
    sigma = obs.sigma[sel] if obs.sigma is not None else 1.0
    inter = intersect(block.obs_image[sel], pidx.ravel(), obs.pixels[sel], rot, trans, block.camera, sigma_px=sigma, point_ids=names.astype(object))
    if len(inter) < MIXUP_MIN_POINTS:
        return None
    dz = np.array([pts.object[known[str(p)], 2] for p in inter.point_ids]) - inter.xyz[:, 2]
    offset = float(np.median(dz))
    n = geoid_undulation_at(*block.origin_geodetic[:2])
    if n is None or abs(n) < MIXUP_MIN_UNDULATION_M:
        return None
    cases = (
        (-n, "the points' heights look orthometric (H = h - N) and the GNSS/INS heights ellipsoidal"),
        (n, "the GNSS/INS heights look orthometric and the points' heights ellipsoidal"),
    )
    for expected, which in cases:
        if abs(offset - expected) < MIXUP_SHARE * abs(n):
            return (
                f"the points' heights differ from the direct georeferencing of their rays by {offset:+.1f} m (median of {len(inter)} points), "
                f"about the geoid undulation here (EGM96: N = {n:+.1f} m): {which}; state the height systems (setting 'points_crs' "
                "with a vertical CRS such as EPSG:25832+5773, setting 'geoid_undulation', or a compound setting 'crs'; docs/heights.md)"
            )
    return None


def with_height_check(quality, block, misalignment, lever_arm):
    """``quality`` (a :class:`~dgeo_graph.estimate.quality.Quality`) with the reason of
    :func:`height_mixup_reason`, suspect at least, where there is one."""
    from dgeo_graph.estimate.quality import worst

    reason = height_mixup_reason(block, misalignment, lever_arm)
    if reason is None:
        return quality
    return dataclasses.replace(quality, status=worst(quality.status, "suspect"), reasons=(*quality.reasons, reason))
