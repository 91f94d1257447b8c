"""Image observations, control/check points and the INS file's position sigmas (the inputs
of ``dgeo bundle`` and ``dgeo georef``).

* **Observations** CSV: ``image_id, point_id, x, y`` [px, COLMAP pixels:
  :mod:`dgeo_graph.georef.camera`], optional ``sigma_x, sigma_y`` [px] (both or none, > 0).
  A pair (image, point) observed twice, a non-finite pixel and, given the camera, a pixel
  outside the image are errors naming the line.
* **Points** CSV: ``point_id``, the position columns of the CRS (``easting, northing,
  height`` ...), optional ``sigma_<column>`` [m] (all three or none, >= 0; 0 = fixed) and
  ``role`` = ``control`` | ``check`` (default control). Points without a row are tie points.
  Optional ``crs``: each row's CRS (``EPSG:25832+5773``; all of one kind of position
  columns), which wins over the CRS the caller gives; optional ``geoid_undulation`` [m]:
  the row's heights are orthometric, N (the geoid's height above the ellipsoid, h = H + N)
  given (docs/heights.md).
* **Angular rates** of an INS file: ``rate_x, rate_y, rate_z``, the body-frame angular rate
  (x forward, y right, z down: the frame of roll, pitch, heading; what the INS's gyros
  measure, earth rotation removed) in the file's angle unit per second (setting
  'ins_angle_unit': deg/s by default), all three or none.
* **Position sigmas** of an INS file: ``sigma_<column>`` for its three position columns
  (``sigma_easting, sigma_northing, sigma_height``) [m], taken along east, north, up.

Every problem is an :class:`~dgeo_graph.errors.InputError` whose one line names the file,
the line and the column.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.io import fastcsv, limits
from dgeo_graph.io.tables import Table, id_column, number_column, read_table, require_columns, shown
from dgeo_graph.units import to_rad

__all__ = [
    "ObservationRecords",
    "PointRecords",
    "POINT_ROLES",
    "MAX_UNDULATION_M",
    "check_undulation",
    "read_observations",
    "read_points",
    "read_position_sigma",
]

#: the roles a points file may give
POINT_ROLES = ("control", "check")


@dataclass(frozen=True)
class ObservationRecords:
    """Image observations: ``image_ids``, ``point_ids`` (N,) str; ``pixels`` (N, 2) [px];
    ``sigma`` (N, 2) [px] or None; ``lines`` (N,) the file's line numbers (or None) and
    ``source`` the file (several files: their names joined, and ``sources`` (N,) each
    observation's file)."""

    image_ids: np.ndarray
    point_ids: np.ndarray
    pixels: np.ndarray
    sigma: np.ndarray | None = None
    lines: np.ndarray | None = None
    source: str = "<memory>"
    sources: np.ndarray | None = None
    #: the reader's ``{"image": (ids, codes, distinct), "point": ...}``: ``ids`` the very array
    #: of ``image_ids`` (``point_ids``) that ``distinct[codes]`` made; :meth:`image_index` and
    #: :meth:`point_index` use it while that array is still the record's (not after a replace)
    codes: dict | None = field(default=None, repr=False, compare=False)
    _index: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.image_ids)

    def image_index(self) -> tuple:
        """(names (U,) str sorted, inverse (N,) intp): ``np.unique`` of the image ids as text,
        with ``return_inverse``."""
        return self._sorted(self.image_ids, "image")

    def point_index(self) -> tuple:
        """(names (U,) str sorted, inverse (N,) intp): ``np.unique`` of the point ids as text,
        with ``return_inverse`` (kept after the first call: the problem's obs_point)."""
        kept = self._index.get("point")
        if kept is None or kept[0] is not self.point_ids:
            names, inverse = self._sorted(self.point_ids, "point")
            names.flags.writeable = inverse.flags.writeable = False  # shared by every caller: none may change them
            kept = self._index["point"] = (self.point_ids, names, inverse)
        return kept[1], kept[2]

    def _sorted(self, ids, which: str) -> tuple:
        made = None if self.codes is None else self.codes.get(which)
        if made is not None and made[0] is ids:  # the reader's codes: a sort of the distinct texts only
            return fastcsv.sorted_codes(made[2], made[1])
        return fastcsv.unique_texts(ids)

    def where(self, k: int) -> str:
        """``file: line n`` of observation ``k`` (for messages)."""
        source = self.source if self.sources is None else str(self.sources[k])
        if self.lines is not None and self.lines[k] > 0:
            return f"{source}: line {int(self.lines[k])}"
        return f"{source}: observation {k + 1}"


@dataclass(frozen=True)
class PointRecords:
    """Control and check points: ``ids``; ``positions`` (P, 3) in the CRS's position columns;
    ``object`` (P, 3) [m] the same in an object frame (None until a frame is chosen);
    ``sigma`` (P, 3) [m] (east, north, height); ``role`` (P,) ``control`` | ``check``;
    ``row_crs`` (P,) each row's PositionCRS where the file has a ``crs`` column (one object
    per CRS named; ``position_crs`` is the first row's), else None (all in ``position_crs``); ``undulation`` (P,) [m] the file's
    ``geoid_undulation`` column or None; ``geodetic`` (lat, lon [rad], ellipsoidal h [m]) on
    the datum of the positions the points are used with, where computed (else None)."""

    ids: np.ndarray
    positions: np.ndarray
    object: np.ndarray | None
    sigma: np.ndarray
    role: np.ndarray
    position_crs: PositionCRS
    source: str = "<memory>"
    row_crs: np.ndarray | None = None
    undulation: np.ndarray | None = None
    geodetic: tuple | None = None

    def __len__(self) -> int:
        return len(self.ids)


#: largest |geoid undulation| [m] accepted (EGM96 spans -107 m to +86 m): beyond it the
#: number is no geoid height (a height, or feet)
MAX_UNDULATION_M = 150.0


def check_undulation(values, where, key: str | None = None) -> None:
    """Refuse geoid undulations that cannot be ones (not finite, beyond MAX_UNDULATION_M);
    ``where(k)``: the message's start for value k; ``key``: the setting they come from."""
    values = np.atleast_1d(np.asarray(values, dtype=float))
    bad = np.flatnonzero(~(np.abs(values) <= MAX_UNDULATION_M))
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"{where(k)}: {float(values[k]):g} m is no geoid undulation (the geoid's height above the ellipsoid lies within "
            f"+-{MAX_UNDULATION_M:g} m; EGM96: -107 m to +86 m)",
            key=key,
        )


def _row_crs(table: Table, default: PositionCRS) -> tuple:
    """(the first row's CRS, each row's CRS) from the ``crs`` column (module docstring), or
    (default, None) without it."""
    from dgeo_graph.errors import GeodesyError

    if "crs" not in table.header:
        return default, None
    texts = _text_column(table, "crs")
    known = {}
    for k, text in enumerate(texts):
        if text not in known:
            try:
                known[text] = PositionCRS.from_user(text)
            except GeodesyError as exc:
                raise InputError(f"{table.path}: line {table.line(k)}: column 'crs': {exc}", file=table.path, line=table.line(k), column="crs") from None
            first = known[texts[0]]
            if known[text].position_columns != first.position_columns:
                raise InputError(
                    f"{table.path}: line {table.line(k)}: column 'crs': {text} has positions {', '.join(known[text].position_columns)}, line "
                    f"{table.line(0)}'s {texts[0]} {', '.join(first.position_columns)}; one points file holds one kind of positions"
                )
    return known[texts[0]], np.array([known[t] for t in texts], dtype=object)


def _text_codes(table: Table, name: str, ids: bool = True) -> tuple:
    """(codes (N,) int64, values (U,) object) of column ``name``: stripped, non-empty text,
    repeats allowed, ``values[codes]`` the cells (one str per distinct text,
    :func:`~dgeo_graph.io.fastcsv.text_codes`); ``ids``: no control character either."""
    i = table.column(name)
    if table._plain is not None:  # (a column of numbers is read again as text)
        found = fastcsv.text_codes(table._plain.column(i) if table._plain.is_text(i) else table._plain.text_column(i))
        if found is not None:
            return found
    cells = table._cells(i)
    where, codes = {}, np.empty(len(cells), dtype=np.int64)
    for k, text in enumerate(cells):
        value = text.strip() if isinstance(text, str) else ""
        if not value:
            raise InputError(f"{table.path}: line {table.line(k)}: column {name!r} is empty")
        if ids and limits.control_at((value,)) is not None:
            raise InputError(limits.control_message(table.path, table.line(k), name, value))
        codes[k] = where.setdefault(value, len(where))
    values = np.empty(len(where), dtype=object)
    values[:] = list(where)
    return codes, values


def _text_column(table: Table, name: str, ids: bool = True) -> np.ndarray:
    """Column ``name`` as stripped, non-empty text (repeats allowed; :func:`_text_codes`)."""
    codes, values = _text_codes(table, name, ids)
    return values[codes]


def _first_repeat(image_codes: np.ndarray, point_codes: np.ndarray, n_points: int) -> tuple | None:
    """(row, row of its first occurrence) of the first row whose (image, point) pair came
    before, or None; one int64 key per row, sorted (no strings built)."""
    key = image_codes * n_points + point_codes
    order = np.argsort(key, kind="stable")  # equal keys in row order
    key = key[order]
    same = np.flatnonzero(key[1:] == key[:-1]) + 1
    if not same.size:
        return None
    k = int(order[same].min())
    first = int(order[np.searchsorted(key, image_codes[k] * n_points + point_codes[k])])
    return k, first


def _sigma_pair(table: Table, names, *, zero_ok: bool):
    present = [n for n in names if n in table.header]
    if not present:
        return None
    if len(present) != len(names):
        missing = [n for n in names if n not in table.header]
        raise InputError(f"{table.path}: has {', '.join(present)} but not {', '.join(missing)} (give all or none)")
    sig = np.stack([number_column(table, n) for n in names], axis=-1)
    bad = np.argwhere(sig < 0 if zero_ok else sig <= 0)
    if bad.size:
        k, j = bad[0]
        limit = ">= 0 (0: fixed)" if zero_ok else "> 0"
        raise InputError(f"{table.path}: line {table.line(k)}: column {names[j]!r}: a standard deviation must be {limit}")
    return sig


def read_observations(path, camera=None) -> ObservationRecords:
    """Read an observations file (module docstring); with ``camera``
    (:class:`~dgeo_graph.georef.camera.Camera`) every pixel must lie inside the image."""
    table = read_table(path)
    require_columns(table, ("image_id", "point_id", "x", "y"), "image_id, point_id, x, y [px]")
    if len(table) == 0:
        raise InputError(f"{table.path}: no observations")
    (image_codes, image_names), (point_codes, point_names) = _text_codes(table, "image_id"), _text_codes(table, "point_id")
    pixels = np.stack([number_column(table, "x"), number_column(table, "y")], axis=-1)
    sigma = _sigma_pair(table, ("sigma_x", "sigma_y"), zero_ok=False)
    lines = table.lines
    images, points = image_names[image_codes], point_names[point_codes]
    repeat = _first_repeat(image_codes, point_codes, len(point_names))
    if repeat is not None:
        k, first = repeat
        raise InputError(
            f"{table.path}: line {lines[k]}: duplicate observation of point {shown(points[k])} in image {shown(images[k])} (first on line {lines[first]})"
        )
    if camera is not None:
        from dgeo_graph.georef.camera import in_image

        outside = np.flatnonzero(~in_image(pixels, camera))
        if outside.size:
            k = int(outside[0])
            raise InputError(
                f"{table.path}: line {lines[k]}: pixel ({pixels[k, 0]:g}, {pixels[k, 1]:g}) lies outside the "
                f"{camera.width:g} x {camera.height:g} image (COLMAP pixels: 0 <= x < width, 0 <= y < height)"
            )
    small = np.int32 if max(len(image_names), len(point_names)) < 2**31 else np.int64  # 4 bytes a row each, kept with the records
    codes = {"image": (images, image_codes.astype(small), image_names), "point": (points, point_codes.astype(small), point_names)}
    del image_codes, point_codes
    return ObservationRecords(images, points, pixels, sigma, lines, table.path, codes=codes)


def read_points(path, position_crs: PositionCRS) -> PointRecords:
    """Read a points file (module docstring) with positions in ``position_crs``'s columns
    (or in its ``crs`` column's CRSs)."""
    table = read_table(path)
    position_crs, row_crs = _row_crs(table, position_crs)
    cols = position_crs.position_columns
    require_columns(table, ("point_id", *cols), f"point_id, {', '.join(cols)} (positions in {position_crs.name})")
    ids = np.asarray(id_column(table, "point_id"), dtype=object)
    positions = np.stack([number_column(table, c) for c in cols], axis=-1)
    sigma = _sigma_pair(table, tuple(f"sigma_{c}" for c in cols), zero_ok=True)
    if sigma is None:
        sigma = np.zeros((len(table), 3))
    if "role" in table.header:
        role = np.array([r.lower() for r in _text_column(table, "role", ids=False)], dtype=object)
        bad = np.flatnonzero(~np.isin(role, POINT_ROLES))
        if bad.size:
            k = int(bad[0])
            raise InputError(f"{table.path}: line {table.line(k)}: column 'role': {shown(role[k])}; expected control or check")
    else:
        role = np.full(len(table), "control", dtype=object)
    undulation = None
    if "geoid_undulation" in table.header:
        undulation = number_column(table, "geoid_undulation")
        check_undulation(undulation, lambda k: f"{table.path}: line {table.line(k)}: column 'geoid_undulation'")
    return PointRecords(ids, positions, None, sigma, role, position_crs, table.path, row_crs, undulation)


def read_strip_column(path):
    """{photo id: strip} of an INS file's ``strip`` column, or None without one (an empty
    cell is an InputError naming its line)."""
    table = read_table(path)
    if "strip" not in table.header:
        return None
    ids, strips = id_column(table), _text_column(table, "strip")
    return dict(zip(ids, strips))


#: the velocity columns of an INS file, north, east, down [m/s] (either spelling)
VELOCITY_COLUMNS = (("v_north", "v_east", "v_down"), ("velocity_north", "velocity_east", "velocity_down"))


def read_velocity_columns(path):
    """({photo id: (v_north, v_east, v_down)} [m/s], the column names) of an INS file, or
    None without velocity columns (a non-numeric cell is an InputError naming its line)."""
    table = read_table(path)
    for names in VELOCITY_COLUMNS:
        if all(n in table.header for n in names):
            v = np.stack([number_column(table, n) for n in names], axis=-1)
            return dict(zip(id_column(table), v)), names
    return None


#: the body-frame angular rate columns of an INS file [angle unit / s]
RATE_COLUMNS = ("rate_x", "rate_y", "rate_z")


def read_rate_columns(path, angle_unit: str = "deg"):
    """{photo id: (rate_x, rate_y, rate_z)} [rad/s] (body frame; the module docstring) of an INS
    file whose angles are in ``angle_unit``, or None without rate columns; one or two of the
    three, or a non-numeric cell, is an InputError naming the column or line."""
    table = read_table(path)
    present = [n for n in RATE_COLUMNS if n in table.header]
    if not present:
        return None
    missing = [n for n in RATE_COLUMNS if n not in table.header]
    if missing:
        raise InputError(
            f"{path}: angular rate columns {', '.join(present)} without {', '.join(missing)} (give all of rate_x, rate_y, rate_z)", file=path, column=missing[0]
        )
    rates = to_rad(np.stack([number_column(table, n) for n in RATE_COLUMNS], axis=-1), angle_unit)
    return dict(zip(id_column(table), rates))


def read_position_sigma(path, position_crs: PositionCRS):
    """(N, 3) [m] position sigmas of an INS file (``sigma_<position column>``), or None."""
    table = read_table(path)
    return _sigma_pair(table, tuple(f"sigma_{c}" for c in position_crs.position_columns), zero_ok=False)
