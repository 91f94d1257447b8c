"""The object frame's choice and origin for a block: the default frame of a convention, the
check that a frame and origin fit the convention, and the origin P0 (given, or the block
centre) as geodetic coordinates.

Shared by the chain's users (exterior orientation, calibration problems, the bundle).
Messages name settings (``setting 'origin'``); the command line shows them as flags.
"""

from __future__ import annotations

import math

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.geometry.geodesy import ecef_from_geodetic, geodetic_from_ecef
from dgeo_graph.records import InsRecords


def block_centre(ins: InsRecords):
    """Default origin P0: the centre of the block (lat, lon [rad] of the mean ECEF
    position's ellipsoid normal; mean ellipsoidal height)."""
    x, y, z = ecef_from_geodetic(ins.lat, ins.lon, ins.height, ins.position_crs.ellipsoid)
    lat0, lon0, _ = geodetic_from_ecef(np.mean(x), np.mean(y), np.mean(z), ins.position_crs.ellipsoid)
    return float(lat0), float(lon0), float(np.mean(ins.height))


#: farthest a user's origin P0 may lie from the nearest photo, horizontally [m]. The
#: tangent plane's z axis is the plumb line of P0 only: at a distance d it is tilted from
#: the photo's vertical by d / R (100 km: 0.9 deg = 1.0 gon), so phi and omega stop reading
#: as tilts; the default P0 is the block centre, and an origin this far from every photo is
#: a mistake (northing and easting swapped, wrong zone, a typo), not a design choice.
MAX_ORIGIN_DISTANCE_M = 100e3

#: largest |ellipsoidal height| of a user's origin P0 [m] (aerial blocks fly below 20 km)
MAX_ORIGIN_HEIGHT_M = 100e3


def _fmt(v) -> str:
    return f"{float(v):.10g}"


def check_frame(convention, frame: str, origin=None) -> None:
    """A convention that fixes its object frame (yaw/pitch/roll: ``local-level``) takes only
    that one, and the others never take it; the local level frame has no origin."""
    own = getattr(convention, "object_frame", None)
    if own is not None and frame != own:
        raise InputError(
            f"setting 'system' = {convention.name}: its angles refer to the {own} frame (ENU at each photo, true north); "
            f"setting 'frame' = {frame} does not apply (leave it out)",
            key="frame",
        )
    if own is None and frame == "local-level":
        raise InputError(
            f"setting 'frame' = local-level is the frame of the yaw/pitch/roll conventions; {convention.name} angles refer to a tangent plane or a map grid",
            key="frame",
        )
    if frame == "local-level" and origin is not None:
        raise InputError("origin: the local level frame of yaw/pitch/roll is at each photo and has no origin; leave it out", key="origin")


def resolve_origin(ins: InsRecords, origin=None):
    """Origin P0 as geodetic (lat, lon [rad], h [m]): from ``origin`` given in the position
    CRS's columns (e.g. easting, northing, height), else the block centre.

    A given origin must convert to a finite point on the ellipsoid, within
    :data:`MAX_ORIGIN_HEIGHT_M` of it and within :data:`MAX_ORIGIN_DISTANCE_M`
    (horizontally) of the nearest photo; else :class:`~dgeo_graph.io.InputError`.
    """
    if origin is None:
        return block_centre(ins)
    pcrs = ins.position_crs
    columns = ", ".join(pcrs.position_columns)
    crs_name = pcrs.crs.to_string()
    try:
        p = np.asarray(origin, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"origin: expected three numbers ({columns} in {crs_name}), got {origin!r}", key="origin") from None
    given = f"setting 'origin' = {','.join(_fmt(v) for v in p)} ({columns} in {crs_name})"
    if not np.all(np.isfinite(p)):
        raise InputError(f"{given}: expected three finite numbers", key="origin")
    with np.errstate(all="ignore"):
        lat0, lon0, h0 = (float(v) for v in pcrs.geodetic_from_positions(p[0], p[1], p[2]))
    if not (math.isfinite(lat0) and math.isfinite(lon0) and math.isfinite(h0) and abs(lat0) <= math.pi / 2):
        raise InputError(
            f"{given}: does not convert to a point on the ellipsoid in CRS {crs_name}; expected a point near the block (default: its centre)", key="origin"
        )
    if abs(h0) > MAX_ORIGIN_HEIGHT_M:
        raise InputError(
            f"{given}: its ellipsoidal height {h0:.0f} m is more than {MAX_ORIGIN_HEIGHT_M / 1e3:.0f} km from the ellipsoid; "
            f"expected a point near the block (default: its centre)",
            key="origin",
        )
    if len(ins.lat):
        # horizontal distance: the chord between the points' feet on the ellipsoid, as an
        # arc of a sphere of radius a (within 1 % of the geodesic at any distance)
        ell = pcrs.ellipsoid
        x, y, z = ecef_from_geodetic(np.asarray(ins.lat, float), np.asarray(ins.lon, float), np.zeros(len(ins.lat)), ell)
        x0, y0, z0 = ecef_from_geodetic(lat0, lon0, 0.0, ell)
        chord = float(np.min(np.sqrt((x - x0) ** 2 + (y - y0) ** 2 + (z - z0) ** 2)))
        nearest = 2.0 * ell.a * math.asin(min(chord / (2.0 * ell.a), 1.0))
        if not nearest <= MAX_ORIGIN_DISTANCE_M:
            raise InputError(
                f"{given}: is {nearest / 1e3:.0f} km from the nearest photo (more than {MAX_ORIGIN_DISTANCE_M / 1e3:.0f} km); "
                f"expected a point near the block (default: its centre)",
                key="origin",
            )
    return lat0, lon0, h0


def default_frame(convention, frame: str | None = None) -> str:
    """``frame``, or the convention's own (yaw/pitch/roll: ``local-level``), or ``tangent``."""
    if frame is not None:
        return frame
    return getattr(convention, "object_frame", None) or "tangent"
