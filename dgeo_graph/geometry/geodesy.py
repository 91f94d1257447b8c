"""Geodesy on pyproj: geodetic <-> ECEF, nav frames, object frames, transport rate, lever arm.

Frames and names follow the conventions spec in :mod:`dgeo_graph.rotations`. Latitudes and
longitudes are geodetic, in radians, on the ellipsoid of the coordinate reference system
the positions came in (WGS84 for EPSG:4326/4979/4978; Bessel 1841 for DHDN / Gauss-Krüger,
and so on): the chain never applies a datum shift, so the plumb-line approximation (the
ellipsoid normal) is the one of the user's own datum. Heights are ellipsoidal; a CRS
with a vertical (gravity-related) component is converted with pyproj, and refused when
pyproj could only do it with a "ballpark" transformation that leaves h unchanged.

Object frames (the photogrammetric E-system, x east, y north, z up):

``tangent``            a local tangent plane (ENU) at an origin P0 (paper §4; Tables 4-5).
                       ``object_from_nav_i = T_n^E @ nav0_from_ecef @ ecef_from_nav_i``.
``grid``               a map grid (any projected CRS): local vertical and grid north at
                       each photo, ``object_from_nav_i = rot_z(gamma_i) @ T_n^E`` with gamma_i
                       the meridian convergence from pyproj (positive where grid north lies
                       east of true north; grid bearing = true azimuth - gamma). Both
                       grid frames assume the CRS's axes point east and north (any order):
                       others (Lo15 westing/southing, Krovak) are refused, see
                       :func:`check_grid_axes`.
``grid-differential``  the paper's differential C_n0^n' in the consistent first-order form
                       of DESIGN.md §2 (e_n = +(lam_i - lam_0) cos phi, e_e = -(phi_i - phi_0),
                       e_v = (lam_0 - lam_cm) sin phi); agrees with ``grid`` to second order
                       when the origin is on the central meridian (see the class docstring).
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import numpy as np
import pyproj

from dgeo_graph.errors import GeodesyError

from dgeo_graph.geometry.rotations import _stack, rot_z

#: T_n^E: nav (NED) -> object (ENU) axis change (paper §4)
OBJECT_FROM_NAV_AXES = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

OBJECT_FRAMES = ("tangent", "grid", "grid-differential", "local-level")
#: the object frame of the yaw/pitch/roll conventions (and only theirs)
LOCAL_LEVEL = "local-level"


@dataclass(frozen=True)
class Ellipsoid:
    """A reference ellipsoid: semi-major axis [m] and inverse flattening."""

    a: float
    rf: float
    name: str = ""

    @property
    def f(self) -> float:
        return 1.0 / self.rf

    @property
    def e2(self) -> float:
        return self.f * (2.0 - self.f)

    def meridian_radius(self, lat):
        """Radius of curvature in the meridian, M(phi) [m]."""
        s = np.sin(lat)
        return self.a * (1.0 - self.e2) / (1.0 - self.e2 * s * s) ** 1.5

    def prime_vertical_radius(self, lat):
        """Radius of curvature in the prime vertical, N(phi) [m]."""
        s = np.sin(lat)
        return self.a / np.sqrt(1.0 - self.e2 * s * s)


WGS84 = Ellipsoid(6378137.0, 298.257223563, "WGS 84")


def _short_name(crs: pyproj.CRS) -> str:
    """'EPSG:3857 (WGS 84 / Pseudo-Mercator)', or the name alone: never a whole WKT in a message."""
    code = crs.to_authority()
    if code:
        return f"{code[0]}:{code[1]} ({crs.name})"
    text = str(getattr(crs, "srs", "") or "").replace(" +type=crs", "")
    return repr(text) if text and len(text) <= 120 and "[" not in text else repr(crs.name)


def ellipsoid_of(crs) -> Ellipsoid:
    """The ellipsoid of a pyproj CRS (or anything ``pyproj.CRS`` accepts)."""
    crs = crs if isinstance(crs, pyproj.CRS) else pyproj.CRS(crs)  # keep the user's text in .srs
    ell = crs.ellipsoid
    if ell is None:
        raise GeodesyError(f"CRS {_short_name(crs)} has no ellipsoid")
    rf = ell.inverse_flattening
    if not rf or not math.isfinite(rf):  # a sphere
        raise GeodesyError(f"CRS {_short_name(crs)} uses a sphere; an ellipsoid is needed")
    return Ellipsoid(float(ell.semi_major_metre), float(rf), ell.name)


@functools.lru_cache(maxsize=16)
def _cart(ellipsoid: Ellipsoid) -> pyproj.Transformer:
    return pyproj.Transformer.from_pipeline(f"+proj=cart +a={ellipsoid.a!r} +rf={ellipsoid.rf!r}")


def ecef_from_geodetic(lat, lon, height, ellipsoid: Ellipsoid = WGS84):
    """Geodetic (lat, lon [rad], ellipsoidal height [m]) -> ECEF (x, y, z) [m] via pyproj."""
    x, y, z = _cart(ellipsoid).transform(lon, lat, height, radians=True)
    return np.asarray(x), np.asarray(y), np.asarray(z)


def geodetic_from_ecef(x, y, z, ellipsoid: Ellipsoid = WGS84):
    """ECEF (x, y, z) [m] -> geodetic (lat, lon [rad], ellipsoidal height [m]) via pyproj."""
    lon, lat, h = _cart(ellipsoid).transform(x, y, z, radians=True, direction="INVERSE")
    return np.asarray(lat), np.asarray(lon), np.asarray(h)


def nav_from_ecef(lat, lon):
    """C_e^n: ECEF -> nav (NED) at geodetic lat, lon [rad]; (3, 3) or (N, 3, 3).

    ``[[-sin(lat) cos(lon), -sin(lat) sin(lon),  cos(lat)],
       [-sin(lon),           cos(lon),           0       ],
       [-cos(lat) cos(lon), -cos(lat) sin(lon), -sin(lat)]]``
    (DESIGN.md §2: the paper prints R_z(lon) with a wrong sign and drops cos(lon) from
    element (3,1)).
    """
    sp, cp = np.sin(lat), np.cos(lat)
    sl, cl = np.sin(lon), np.cos(lon)
    return _stack([[-sp * cl, -sp * sl, cp], [-sl, cl, np.zeros_like(sl)], [-cp * cl, -cp * sl, -sp]])


def transport_rate_nav(lat, height, v_north, v_east, ellipsoid: Ellipsoid = WGS84):
    """Transport rate omega_en^n [rad/s] (paper §2) with the ellipsoid's radii of curvature.

    ``(v_e / (N + h), -v_n / (M + h), -v_e tan(lat) / (N + h))`` with N the prime-vertical and
    M the meridian radius (the paper's R_E and R_N). Returns (..., 3).
    """
    rn = ellipsoid.meridian_radius(lat) + height
    re = ellipsoid.prime_vertical_radius(lat) + height
    v_north = np.asarray(v_north, dtype=float)
    v_east = np.asarray(v_east, dtype=float)
    return np.stack(np.broadcast_arrays(v_east / re, -v_north / rn, -v_east * np.tan(lat) / re), axis=-1)


def lever_arm_nav(nav_from_body_matrix, lever_arm_body):
    """r^n = C_b^n r^b (paper §2): a body-frame lever arm expressed in the nav frame."""
    return np.einsum("...ij,...j->...i", np.asarray(nav_from_body_matrix, float), np.asarray(lever_arm_body, float))


def apply_lever_arm(lat, lon, height, nav_from_body_matrix, lever_arm_body, ellipsoid: Ellipsoid = WGS84):
    """Position of the point at ``lever_arm_body`` from the INS reference point.

    The offset r^n = C_b^n r^b is taken into ECEF with ``ecef_from_nav`` at the INS point
    and added there (exact, no small-offset approximation). Returns (lat, lon, height).
    """
    r_nav = lever_arm_nav(nav_from_body_matrix, lever_arm_body)
    ecef_from_nav = np.swapaxes(nav_from_ecef(lat, lon), -1, -2)
    r_ecef = np.einsum("...ij,...j->...i", ecef_from_nav, r_nav)
    x, y, z = ecef_from_geodetic(lat, lon, height, ellipsoid)
    return geodetic_from_ecef(x + r_ecef[..., 0], y + r_ecef[..., 1], z + r_ecef[..., 2], ellipsoid)


# --------------------------------------------------------------------------------------
# Positions in a user's CRS
# --------------------------------------------------------------------------------------


def _is_ballpark(description: str) -> bool:
    return "ballpark" in description.lower()


@dataclass(frozen=True)
class PositionCRS:
    """A user CRS for positions, with the conversion to geodetic coordinates on its datum.

    ``kind`` is ``projected`` (easting, northing, height), ``geographic`` (lat, lon, height;
    degrees in files) or ``geocentric`` (x, y, z). ``geodetic_from_positions`` returns
    lat, lon [rad] and the ellipsoidal height [m] on ``ellipsoid``.
    """

    crs: pyproj.CRS
    kind: str
    ellipsoid: Ellipsoid
    has_vertical: bool

    @classmethod
    def from_user(cls, text: str) -> "PositionCRS":
        try:
            crs = pyproj.CRS.from_user_input(text)
        except pyproj.exceptions.CRSError as exc:
            raise GeodesyError(f"unknown CRS {text!r}: {str(exc).splitlines()[0]}") from None
        # pyproj's is_vertical is also true for a compound CRS with a vertical part
        has_vertical = crs.is_compound or crs.is_vertical
        horizontal = crs.sub_crs_list[0] if crs.is_compound else crs
        if crs.is_vertical and not crs.is_compound:
            raise GeodesyError(f"CRS {text!r} is a vertical CRS only; give a horizontal or compound CRS")
        if horizontal.is_projected:
            kind = "projected"
        elif horizontal.is_geocentric:
            kind = "geocentric"
        elif horizontal.is_geographic:
            kind = "geographic"
        else:
            raise GeodesyError(f"CRS {text!r} is neither projected, geographic nor geocentric")
        if kind == "geographic":
            f_lat, f_lon, pm = angular_units(horizontal)
            if abs(f_lat - math.pi / 180) > 1e-15 or abs(f_lon - math.pi / 180) > 1e-15 or pm != 0.0:
                raise GeodesyError(
                    f"CRS {text!r} ({crs.name}) has its latitude and longitude in {horizontal.axis_info[0].unit_name} from the "
                    f"{horizontal.prime_meridian.name} meridian; dgeo reads lat, lon in degrees from Greenwich: give the "
                    f"geographic CRS of the same datum with Greenwich degrees (or the projected CRS)"
                )
        return cls(crs=crs, kind=kind, ellipsoid=ellipsoid_of(horizontal), has_vertical=has_vertical)

    @property
    def name(self) -> str:
        return self.crs.name

    @property
    def position_columns(self) -> tuple:
        return {"projected": ("easting", "northing", "height"), "geographic": ("lat", "lon", "height"), "geocentric": ("x", "y", "z")}[self.kind]

    @functools.cached_property
    def _geodetic3d(self) -> pyproj.CRS:
        horizontal = self.crs.sub_crs_list[0] if self.crs.is_compound else self.crs
        geod = horizontal.geodetic_crs
        return pyproj.CRS(geod.to_3d()) if hasattr(geod, "to_3d") else geod

    @functools.cached_property
    def _to_geodetic(self) -> pyproj.Transformer:
        if self.kind == "geocentric":
            return _cart(self.ellipsoid)
        if self.has_vertical:
            source, target = self.crs, self._geodetic3d
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                group = pyproj.transformer.TransformerGroup(source, target, always_xy=True)
            usable = [t for t in group.transformers if not _is_ballpark(t.description)]
            if not usable:
                raise GeodesyError(
                    f"CRS {self.crs.name!r} has gravity-related heights, and pyproj has no "
                    f"geoid model installed to turn them into ellipsoidal heights (it would "
                    f"silently use a 'ballpark' transformation that leaves h unchanged); install "
                    f"the geoid grid (pyproj.sync / PROJ_DATA) or give ellipsoidal heights"
                )
            return usable[0]
        # without a vertical part only lon, lat are converted (h is ellipsoidal already):
        # to the 2D base geographic CRS, a pure inverse projection; PROJ cannot build the
        # operation to a 3D-promoted one for some CRSs (EPSG:22275 Cape / Lo15)
        horizontal = self.crs.sub_crs_list[0] if self.crs.is_compound else self.crs
        try:
            return pyproj.Transformer.from_crs(self.crs, horizontal.geodetic_crs, always_xy=True)
        except pyproj.exceptions.ProjError as exc:
            raise GeodesyError(f"CRS {self.crs.name!r}: pyproj cannot convert its positions to geodetic coordinates ({str(exc).splitlines()[0]})") from None

    @functools.cached_property
    def _angles_of_geodetic(self) -> tuple:
        """(rad per unit of latitude, of longitude, prime meridian [rad east of Greenwich]) of
        the geodetic CRS the positions are transformed to: pyproj returns its units (grads
        for NTF (Paris)) counted from its prime meridian (Paris), not degrees from Greenwich."""
        if self.has_vertical:
            return angular_units(self._geodetic3d)
        horizontal = self.crs.sub_crs_list[0] if self.crs.is_compound else self.crs
        return angular_units(horizontal.geodetic_crs)

    def _lat_lon_rad(self, lat, lon):
        f_lat, f_lon, pm = self._angles_of_geodetic
        return np.asarray(lat, dtype=float) * f_lat, np.asarray(lon, dtype=float) * f_lon + pm

    def _lat_lon_units(self, lat, lon):
        f_lat, f_lon, pm = self._angles_of_geodetic
        return np.asarray(lat, dtype=float) / f_lat, (np.asarray(lon, dtype=float) - pm) / f_lon

    def geodetic_from_positions(self, p1, p2, p3):
        """Position columns (as in :attr:`position_columns`, file units: m or deg) ->
        geodetic lat, lon [rad], ellipsoidal height [m] on :attr:`ellipsoid`."""
        p1, p2, p3 = (np.asarray(v, dtype=float) for v in (p1, p2, p3))
        if self.kind == "geocentric":
            return geodetic_from_ecef(p1, p2, p3, self.ellipsoid)
        if self.kind == "geographic":
            if not self.has_vertical:
                return np.radians(p1), np.radians(p2), p3
            lon, lat, h = self._to_geodetic.transform(p2, p1, p3)
            return (*self._lat_lon_rad(lat, lon), np.asarray(h))
        if self.has_vertical:
            lon, lat, h = self._to_geodetic.transform(p1, p2, p3)
        else:
            lon, lat = self._to_geodetic.transform(p1, p2)
            h = p3
        return (*self._lat_lon_rad(lat, lon), np.asarray(h, dtype=float))

    def positions_from_geodetic(self, lat, lon, height):
        """Inverse of :meth:`geodetic_from_positions`."""
        if self.kind == "geocentric":
            return ecef_from_geodetic(lat, lon, height, self.ellipsoid)
        if self.kind == "geographic" and not self.has_vertical:
            return np.degrees(lat), np.degrees(lon), np.asarray(height, dtype=float)
        lat_deg, lon_deg = self._lat_lon_units(lat, lon)  # in the geodetic CRS's own units
        if self.has_vertical:
            a, b, c = self._to_geodetic.transform(lon_deg, lat_deg, height, direction="INVERSE")
        else:
            a, b = self._to_geodetic.transform(lon_deg, lat_deg, direction="INVERSE")
            c = np.asarray(height, dtype=float)
        if self.kind == "geographic":
            return np.asarray(b), np.asarray(a), np.asarray(c)
        return np.asarray(a), np.asarray(b), np.asarray(c)

    def meridian_convergence(self, lat, lon):
        """Meridian convergence gamma [rad] of a projected CRS at lat, lon [rad], from pyproj.

        Positive where grid north lies east of true north (grid bearing = azimuth - gamma).
        """
        if self.kind != "projected":
            raise GeodesyError(f"the grid frame needs a projected CRS; {self.crs.name!r} is {self.kind}")
        horizontal = self.crs.sub_crs_list[0] if self.crs.is_compound else self.crs
        # Proj.get_factors takes degrees counted from the CRS's prime meridian
        pm = angular_units(horizontal.geodetic_crs)[2]
        lon_pm = (np.asarray(lon, dtype=float) - pm + np.pi) % (2 * np.pi) - np.pi
        factors = _proj_of(horizontal.to_wkt()).get_factors(np.degrees(lon_pm), np.degrees(lat))
        return np.radians(np.asarray(factors.meridian_convergence, dtype=float))

    def central_meridian(self) -> float:
        """lambda_0 of the projection [rad] (for the paper's differential form)."""
        horizontal = self.crs.sub_crs_list[0] if self.crs.is_compound else self.crs
        params = {p.name.lower(): p for p in horizontal.coordinate_operation.params}
        pm = angular_units(horizontal.geodetic_crs)[2]  # the parameter counts from this meridian
        for key in ("longitude of natural origin", "longitude of origin", "longitude of projection centre", "longitude of false origin"):
            if key in params:
                return params[key].value * params[key].unit_conversion_factor + pm
        raise GeodesyError(f"CRS {self.crs.name!r}: no central meridian in its projection parameters")


def angular_units(geographic: pyproj.CRS) -> tuple:
    """(rad per unit of the latitude axis, of the longitude axis, prime meridian longitude
    [rad east of Greenwich]) of a geographic CRS."""
    axes = {a.direction.lower(): a for a in geographic.axis_info}
    f_lat = axes["north"].unit_conversion_factor if "north" in axes else math.pi / 180
    f_lon = axes["east"].unit_conversion_factor if "east" in axes else math.pi / 180
    pmr = geographic.prime_meridian
    pm = float(pmr.longitude) * float(pmr.unit_conversion_factor) if pmr is not None else 0.0
    return float(f_lat), float(f_lon), pm


@functools.lru_cache(maxsize=8)
def _proj_of(wkt: str) -> pyproj.Proj:
    return pyproj.Proj(pyproj.CRS(wkt))


#: largest disagreement [rad] between the grid frame's axes and the CRS's own grid
#: directions of true north and east (pyproj, central differences) accepted by
#: :func:`check_grid_axes`; a wrong axis direction is off by pi/2 or pi
GRID_AXES_TOL = 1e-6


@functools.lru_cache(maxsize=16)
def _grid_axes_problem(wkt: str) -> str | None:
    """Why the grid frames (x, y = the CRS's position columns, z up; rot_z(gamma) T_n^E) do
    not fit this projected CRS's axes, or None when they do."""
    crs = pyproj.CRS(wkt)
    directions = [a.direction.lower() for a in crs.axis_info[:2]]
    shown = f"its axes point {' and '.join(directions) or 'nowhere stated'}"
    if sorted(directions) == ["east", "north"]:
        return None
    # axes described otherwise (polar stereographic: "north along 90 deg E" ...): accept the
    # CRS only if pyproj's own transformation shows the frame's axes are its axes, checked at
    # the centre of its area of use (an axis flip or reflection is the same everywhere)
    area = crs.area_of_use
    if area is None:
        return f"{shown}, and it has no area of use to check the frame at"
    west, south, east, north = area.bounds
    lat = 0.5 * (south + north)
    lon = (west + 0.5 * ((east - west) % 360.0) + 180.0) % 360.0 - 180.0
    step = 1e-5  # deg
    try:
        fwd = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
        x1, y1 = fwd.transform([lon, lon, lon - step], [lat - step, lat, lat])
        x2, y2 = fwd.transform([lon, lon, lon + step], [lat + step, lat, lat])
        gamma = math.radians(float(_proj_of(wkt).get_factors(lon, lat).meridian_convergence))
    except pyproj.exceptions.ProjError:
        return f"{shown}, and pyproj cannot project its area of use's centre to check the frame"
    north_grid = np.array([x2[0] - x1[0], y2[0] - y1[0]])
    east_grid = np.array([x2[2] - x1[2], y2[2] - y1[2]])
    frame = rot_z(gamma) @ OBJECT_FROM_NAV_AXES
    ok = np.all(np.isfinite(np.concatenate([north_grid, east_grid])))
    if ok:
        for nav_axis, grid in ((0, north_grid), (1, east_grid)):
            unit = grid / np.linalg.norm(grid)
            ok = ok and float(np.linalg.norm(frame[:2, nav_axis] - unit)) < GRID_AXES_TOL
    return None if ok else shown


def check_grid_axes(position_crs: "PositionCRS", frame: str = "grid") -> None:
    """Refuse a projected CRS whose axes are not the (east, north) ones the grid frames
    assume (in either order: the position columns are easting, northing whatever the
    CRS's axis order), e.g. EPSG:22275 Cape / Lo15 (westing, southing) or Krovak (southing,
    westing). CRSs whose axes are described otherwise (polar stereographic) pass when
    pyproj's transformation shows the frame's axes to be theirs."""
    horizontal = position_crs.crs.sub_crs_list[0] if position_crs.crs.is_compound else position_crs.crs
    problem = _grid_axes_problem(horizontal.to_wkt())
    if problem is not None:
        raise GeodesyError(
            f"CRS {position_crs.crs.to_string()} ({position_crs.name}): {problem}; frame {frame!r} needs a projected CRS "
            f"whose axes point east and north (in either order); give the positions in such a CRS, or use --frame tangent"
        )


# --------------------------------------------------------------------------------------
# Object frames
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TangentFrame:
    """Local tangent plane (x east, y north, z up) at the origin P0 (lat0, lon0 [rad], h0 [m])."""

    lat0: float
    lon0: float
    h0: float
    ellipsoid: Ellipsoid = WGS84
    name: str = "tangent"

    @property
    def object_from_ecef(self) -> np.ndarray:
        """T_n^E @ C_e^n0 (3, 3)."""
        return OBJECT_FROM_NAV_AXES @ nav_from_ecef(self.lat0, self.lon0)

    def object_from_nav(self, lat, lon):
        """object_from_nav_i = T_n^E @ nav0_from_ecef @ ecef_from_nav_i; (N, 3, 3)."""
        return self.object_from_ecef @ np.swapaxes(nav_from_ecef(lat, lon), -1, -2)

    def object_coordinates(self, lat, lon, height):
        """ENU coordinates [m] of geodetic points in this frame; (..., 3)."""
        x, y, z = ecef_from_geodetic(lat, lon, height, self.ellipsoid)
        x0, y0, z0 = ecef_from_geodetic(self.lat0, self.lon0, self.h0, self.ellipsoid)
        d = np.stack([x - x0, y - y0, z - z0], axis=-1)
        return d @ self.object_from_ecef.T


@dataclass(frozen=True)
class GridFrame:
    """A map grid: local vertical and grid north at each photo (the rigorous frame)."""

    position_crs: PositionCRS
    name: str = "grid"

    def __post_init__(self):
        if self.position_crs.kind == "projected":
            check_grid_axes(self.position_crs, self.name)

    def object_from_nav(self, lat, lon):
        """object_from_nav_i = rot_z(gamma_i) @ T_n^E, gamma_i from pyproj; (N, 3, 3)."""
        gamma = self.position_crs.meridian_convergence(lat, lon)
        return rot_z(gamma) @ OBJECT_FROM_NAV_AXES


@dataclass(frozen=True)
class GridDifferentialFrame:
    """The paper's differential C_n0^n' for grid systems, in the consistent form of DESIGN.md §2.

    ``object_from_nav_i = T_n^E @ C_n0^n' @ nav0_from_ecef @ ecef_from_nav_i`` with
    C_n^n' = [[1, e_v, -e_e], [-e_v, 1, e_n], [e_e, -e_n, 1]] and
    e_n = +(lon_i - lon0) cos(lat0), e_e = -(lat_i - lat0), e_v = (lon0 - lon_cm) sin(lat0).
    First order only. With the origin on the central meridian it agrees with
    :class:`GridFrame` to second order in the distance d from the origin (about 0.0002 deg at
    15 km, 0.005 deg at 70 km). Off the central meridian, with convergence gamma0 at the
    origin, terms of order gamma0 (|cot(lat0)| + 1/2) d / R remain (e_v is the convergence of
    the origin, not of the photo; and it is applied as a first-order matrix before the tilts):
    0.002-0.004 deg at 15 km and 0.01-0.02 deg at 70 km for origins 1-2 deg off the central
    meridian (tests/test_geodesy.py measures both).

    ``printed=True`` gives the paper's printed signs (e_n = -(lon_i - lon0) cos(lat),
    e_e = lat_i - lat0, e_v = (lon_i - lon_cm) sin(lat)), kept only so that a test can
    document that it is inconsistent with the chain.
    """

    lat0: float
    lon0: float
    central_meridian: float
    ellipsoid: Ellipsoid = WGS84
    printed: bool = False
    name: str = "grid-differential"

    def nav_prime_from_nav0(self, lat, lon):
        lat = np.asarray(lat, dtype=float)
        lon = np.asarray(lon, dtype=float)
        if self.printed:
            e_n = -(lon - self.lon0) * np.cos(lat)
            e_e = lat - self.lat0
            e_v = (lon - self.central_meridian) * np.sin(lat)
        else:
            e_n = (lon - self.lon0) * np.cos(self.lat0)
            e_e = -(lat - self.lat0)
            e_v = np.full_like(lat, (self.lon0 - self.central_meridian) * math.sin(self.lat0))
        one = np.ones_like(e_n)
        return _stack([[one, e_v, -e_e], [-e_v, one, e_n], [e_e, -e_n, one]])

    def object_from_nav(self, lat, lon):
        nav0_from_nav = nav_from_ecef(self.lat0, self.lon0) @ np.swapaxes(nav_from_ecef(lat, lon), -1, -2)
        return OBJECT_FROM_NAV_AXES @ self.nav_prime_from_nav0(lat, lon) @ nav0_from_nav


def make_object_frame(frame: str, position_crs: PositionCRS, origin_geodetic=None):
    """Build the object frame ``frame`` (one of :data:`OBJECT_FRAMES`).

    ``origin_geodetic`` = (lat0, lon0, h0) [rad, rad, m] is needed for ``tangent`` and
    ``grid-differential``.
    """
    if frame == "tangent":
        lat0, lon0, h0 = origin_geodetic
        return TangentFrame(float(lat0), float(lon0), float(h0), position_crs.ellipsoid)
    if frame == "grid":
        if position_crs.kind != "projected":
            raise GeodesyError(f"frame 'grid' needs a projected CRS; {position_crs.name!r} is {position_crs.kind}")
        return GridFrame(position_crs)
    if frame == "grid-differential":
        if position_crs.kind != "projected":
            raise GeodesyError(f"frame 'grid-differential' needs a projected CRS; {position_crs.name!r} is {position_crs.kind}")
        check_grid_axes(position_crs, frame)
        lat0, lon0, _ = origin_geodetic
        return GridDifferentialFrame(float(lat0), float(lon0), position_crs.central_meridian(), position_crs.ellipsoid)
    if frame == LOCAL_LEVEL:
        return LocalLevelFrame()
    raise GeodesyError(f"unknown object frame {frame!r}; expected one of {', '.join(OBJECT_FRAMES)}")


@dataclass(frozen=True)
class LocalLevelFrame:
    """The object frame of yaw/pitch/roll conventions: ENU at each photo (true north,
    the photo's plumb line): ``object_from_nav_i = T_n^E``."""

    name: str = LOCAL_LEVEL

    def object_from_nav(self, lat, lon):
        n = np.broadcast(np.asarray(lat), np.asarray(lon)).shape
        return np.broadcast_to(OBJECT_FROM_NAV_AXES, n + (3, 3)).copy()
