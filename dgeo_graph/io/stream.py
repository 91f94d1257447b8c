"""An INS file converted to an EO file chunk by chunk, for flights too big to hold at once.

:func:`convert_ins_csv` gives the bytes of ``write_eo_csv(out, exterior_orientation(
read_ins_csv(path, ...), ...))`` and the messages of these calls, in memory that does not
grow with the rows' count beyond three numbers per row (the latitudes, longitudes and
heights the block centre and the origin's checks need). Two passes over a plain file
(:mod:`dgeo_graph.io.fastcsv`): the positions first (for the origin, from all of them as
:func:`~dgeo_graph.georef.origin.resolve_origin` takes it), then every chunk read with
every check of :func:`~dgeo_graph.io.files.read_ins_csv`, chained and written. A file that
is not plain, or any problem on the way (a bad cell, duplicate ids across chunks, rows
that do not add up), makes it run the three calls on the whole file instead, so that the
message is theirs; the partial output is never renamed into place.
"""

from __future__ import annotations

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.errors import DgeoError
from dgeo_graph.geometry.crs import PositionCRS
from dgeo_graph.geometry.frames import make_object_frame
from dgeo_graph.geometry.geodesy import ecef_from_geodetic, geodetic_from_ecef
from dgeo_graph.georef import chain
from dgeo_graph.georef.eo import ExteriorOrientation, exterior_orientation
from dgeo_graph.georef.origin import check_frame, default_frame, resolve_origin
from dgeo_graph.io import fastcsv, tables
from dgeo_graph.io.files import eo_comment, eo_csv_columns, ins_from_table, position_crs_from_user, read_ins_csv, write_eo_csv
from dgeo_graph.records import InsRecords
from dgeo_graph.units import check_unit

try:
    import pyarrow as pa
    import pyarrow.compute as pc
except ImportError:  # pragma: no cover
    pa = pc = None

#: bytes of the file read per chunk (about 13 000 rows of an INS file; pyarrow reads some
#: chunks ahead, so bigger chunks cost memory and gain no time: 1 M rows took 233 MB at 1 MiB,
#: 312 MB at 4 MiB)
CHUNK_BYTES = 1 << 20


class _WholeFile(Exception):
    """Something only the whole-file path reports (or reads) right."""


def convert_ins_csv(
    path, crs, ins_angle_unit, system, frame, origin, misalignment, misalignment_model, out, photo_angle_unit, chunk_bytes: int = CHUNK_BYTES, on_chunk=None
) -> int:
    """Read the INS file ``path``, compute the exterior orientation of ``system`` in
    ``frame`` (``origin`` in the position columns, None: the block centre; ``misalignment``
    [rad] or None, with its model) and write the EO file ``out`` in ``photo_angle_unit``;
    the number of photos. Same arguments, bytes and messages as the three calls.
    ``on_chunk(eo)``, if given, sees the exterior orientation of every chunk written, e.g. to
    collect warnings; where the streamed pass gives up part-way and the whole file is read
    instead, ``on_chunk(None)`` says "start again" before the whole file's ``eo``."""
    check_unit(ins_angle_unit)
    check_unit(photo_angle_unit)
    position_crs = crs if isinstance(crs, PositionCRS) else position_crs_from_user(crs)
    conv = _conventions.get_any(system) if isinstance(system, str) else system
    try:
        return _streamed(
            str(path), position_crs, ins_angle_unit, conv, frame, origin, misalignment, misalignment_model, out, photo_angle_unit, chunk_bytes, on_chunk
        )
    except (_WholeFile, DgeoError):
        pass
    except Exception as exc:  # pyarrow's errors (a row of another cell count, a cell it cannot read)
        if pa is None or not isinstance(exc, pa.ArrowException):
            raise
    ins = read_ins_csv(path, position_crs, ins_angle_unit)
    eo = exterior_orientation(ins, conv, frame, origin, misalignment, misalignment_model)
    write_eo_csv(out, eo, photo_angle_unit)
    if on_chunk is not None:
        on_chunk(None)
        on_chunk(eo)
    return len(eo.ids)


def _streamed(path, position_crs, angle_unit, conv, frame, origin, misalignment, model, out, photo_angle_unit, chunk_bytes, on_chunk=None) -> int:
    if pa is None:
        raise _WholeFile
    frame = default_frame(conv, frame)
    check_frame(conv, frame, origin)
    if model not in chain.MISALIGNMENT_MODELS:
        raise _WholeFile
    e = None if misalignment is None else np.asarray(misalignment, dtype=float).reshape(3)
    found = fastcsv.plain_batches(path, tables._split_lines, chunk_bytes)
    if found is None:
        raise _WholeFile
    line, cells, expected, batches = found
    header = tables._checked_header(path, line, cells)
    origin_geodetic = _origin(path, header, expected, batches, position_crs, origin)
    object_frame = make_object_frame(frame, position_crs, origin_geodetic)
    rows, ids = 0, []
    with tables.atomic_writer(out, "wb") as fh:
        writer = None
        try:
            for plain in batches():
                ins = ins_from_table(tables.Table(path, header, plain=plain), position_crs, angle_unit)
                phi, omega, kappa = chain.photo_angles_from_ins(ins.roll, ins.pitch, ins.heading, ins.lat, ins.lon, object_frame, conv, e, model)
                eo = ExteriorOrientation(ins, conv, frame, object_frame, origin_geodetic, phi, omega, kappa, e, model)
                names, columns = eo_csv_columns(eo, photo_angle_unit)
                if writer is None:
                    fh.write(eo_comment(eo, photo_angle_unit))
                    writer = fastcsv.CsvWriter(fh, names)
                writer.write(columns)
                if on_chunk is not None:
                    on_chunk(eo)
                column = plain.column(header.index("id"))
                if not fastcsv.stripped_nonempty(column):
                    raise _WholeFile  # (ids with blanks at an end: their stripped text is what must be unique)
                ids.append(_compact_ids(column))
                rows += plain.num_rows
        finally:
            if writer is not None:
                writer.close()
        if writer is None or rows != expected or not _unique(ids):
            raise _WholeFile  # blank lines skipped, or duplicate ids across chunks: the whole-file path says which
    return rows


def _compact_ids(column):
    """A chunk's ids kept for the check across chunks, without the chunk's other columns:
    whole numbers written plainly (1, 2, ... : most INS files) as int64, others as a copy
    of their text."""
    plain_numbers = pc.all(pc.match_substring_regex(column, "^[1-9][0-9]{0,17}$")).as_py()
    if plain_numbers:
        return pc.cast(column, pa.int64()).to_numpy()
    return pa.concat_arrays([pa.array([], pa.string()), *column.chunks])


def _unique(ids: list) -> bool:
    """No id twice across the chunks (sorted, neighbours compared: less memory than a hash
    table of all of them)."""
    if all(isinstance(c, np.ndarray) for c in ids):
        every = np.sort(np.concatenate(ids))
        return not np.any(every[1:] == every[:-1])
    text = pa.chunked_array([pa.array(c.astype(str)) if isinstance(c, np.ndarray) else c for c in ids], pa.string())
    text = text.take(pc.array_sort_indices(text))
    return len(text) < 2 or not pc.any(pc.equal(text.slice(1), text.slice(0, len(text) - 1))).as_py()


def _origin(path, header, expected, batches, position_crs, origin):
    """The origin's geodetic (lat, lon, h) from every row's position (pass one): the block
    centre as :func:`~dgeo_graph.georef.origin.block_centre` computes it (the mean of the
    ECEF positions, computed here chunk by chunk into whole arrays: the same numbers, in
    less memory than holding latitudes and longitudes too), or a given origin checked by
    :func:`~dgeo_graph.georef.origin.resolve_origin` against every photo."""
    cols = position_crs.position_columns
    if not all(c in header for c in cols):
        raise _WholeFile
    index = [header.index(c) for c in cols]
    ell = position_crs.ellipsoid
    keep = [np.empty(expected) for _ in range(4 if origin is None else 2)]
    start = 0
    for batch in batches(index):
        n = batch.num_rows
        if start + n > expected:
            raise _WholeFile
        p = [batch.column(f"c{i}").to_numpy() for i in index]
        with np.errstate(all="ignore"):
            lat, lon, h = position_crs.geodetic_from_positions(*p)
            values = (*ecef_from_geodetic(lat, lon, h, ell), h) if origin is None else (lat, lon)
        for whole, part in zip(keep, values):
            whole[start : start + n] = part
        start += n
    if start != expected:
        raise _WholeFile
    if origin is None:
        x, y, z, h = keep
        with np.errstate(all="ignore"):
            lat0, lon0, _ = geodetic_from_ecef(np.mean(x), np.mean(y), np.mean(z), ell)
        return float(lat0), float(lon0), float(np.mean(h))
    empty = np.empty(0)
    light = InsRecords(
        ids=(),
        roll=empty,
        pitch=empty,
        heading=empty,
        lat=keep[0],
        lon=keep[1],
        height=empty,
        positions=np.empty((0, 3)),
        position_crs=position_crs,
        source=path,
    )
    return resolve_origin(light, origin)
