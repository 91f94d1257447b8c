"""Reader for "Bundle Adjustment in the Large" (BAL) problem files.

Format (Agarwal, Snavely, Seitz, Szeliski, ECCV 2010), a whitespace-separated token stream:

* header: ``num_cameras num_points num_observations``;
* ``num_observations`` records ``camera_index point_index x y`` (pixels, principal point at
  the origin, BAL's y axis as written in the file);
* ``num_cameras`` records of 9 numbers: Rodrigues rotation vector w (rad), translation t,
  focal length f (px), radial distortion k1, k2;
* ``num_points`` records of 3 numbers: the point X in the world frame.

Camera model (the BAL convention, camera looking down its −z axis)::

    P = R(w)·X + t,   p = −P.xy / P.z,   pixel = f·(1 + k1·|p|² + k2·|p|⁴)·p

The fast path parses the whole file with one numpy call; only when that fails is the file
re-scanned line by line to name the first offending line in a :class:`BalFormatError`.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.estimate.bundle.problems import BalProblem

__all__ = ["BalFormatError", "BalProblem", "read_bal"]  # BalProblem: re-exported from estimate


class BalFormatError(InputError):
    """A BAL file that cannot be read; one line naming the file, the line and the problem.

    ``path`` is the file, ``line`` the 1-based line number of the offending token (the last
    line of the file for a truncated one).
    """

    def __init__(self, path: str, line: int, message: str):
        super().__init__(f"{path}:{int(line)}: {message}", file=str(path), line=int(line))
        self.path = str(path)


def _tokens_per_line(data: bytes) -> np.ndarray:
    """Number of whitespace-separated tokens on each line (the slow path, errors only)."""
    return np.array([len(line.split()) for line in data.split(b"\n")], dtype=np.int64)


def _line_of_token(data: bytes, token: int) -> int:
    """1-based line number holding the 0-based ``token``-th token (last line if beyond)."""
    counts = np.cumsum(_tokens_per_line(data))
    line = int(np.searchsorted(counts, token, side="right"))
    return min(line, len(counts) - 1) + 1


def _first_bad_token(data: bytes) -> tuple[int, int, str]:
    """Locate the first token that is not a number: (line, token index, the token)."""
    index = 0
    for number, line in enumerate(data.split(b"\n"), start=1):
        for token in line.split():
            try:
                float(token.replace(b"_", b"x"))  # Python accepts 1_000, numpy does not
            except ValueError:
                return number, index, token.decode("utf-8", "replace")[:60]
            index += 1
    return 1, 0, "(unparsable text)"  # pragma: no cover - numpy refused what Python accepts


def _parse_numbers(path: str, data: bytes) -> np.ndarray:
    """All tokens as float64; a non-numeric token is a BalFormatError naming its line."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            values = np.fromstring(data, dtype=np.float64, sep=" ")  # raises on unmatched data
    except (ValueError, DeprecationWarning):
        line, _, token = _first_bad_token(data)
        raise BalFormatError(path, line, f"expected a number, found {token!r}") from None
    return values


def _header(path: str, data: bytes, values: np.ndarray) -> tuple[int, int, int]:
    """The three counts of the header, validated as non-negative integers."""
    if values.size < 3:
        raise BalFormatError(path, 1, "expected a header 'num_cameras num_points num_observations'")
    head = values[:3]
    if not np.all(np.isfinite(head)) or np.any(head != np.round(head)) or np.any(head < 0):
        raise BalFormatError(path, _line_of_token(data, 0), f"expected three non-negative integer counts, found {head.tolist()}")
    num_cameras, num_points, num_obs = (int(v) for v in head)
    if num_obs > 0 and (num_cameras == 0 or num_points == 0):
        raise BalFormatError(path, 1, f"{num_obs} observations of {num_cameras} cameras and {num_points} points")
    return num_cameras, num_points, num_obs


def _check_indices(path: str, data: bytes, column: np.ndarray, limit: int, offset: int, what: str) -> None:
    """Observation indices must be integers in [0, limit); ``offset`` is the token of row 0."""
    bad = ~np.isfinite(column) | (column != np.round(column)) | (column < 0) | (column >= limit)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        line = _line_of_token(data, offset + 4 * row)
        raise BalFormatError(path, line, f"observation {row}: {what} index {float(column[row]):g} is not an integer in [0, {limit})")


def read_bal(path: str | os.PathLike) -> BalProblem:
    """Read a BAL file into a :class:`BalProblem`.

    Raises :class:`BalFormatError` (a ValueError) for a truncated file, a non-numeric token,
    a non-finite value, an index out of range or a token count that does not match the
    header; OSError for a file that cannot be read.
    """
    path = os.fspath(path)
    with open(path, "rb") as handle:
        data = handle.read()
    values = _parse_numbers(path, data)
    num_cameras, num_points, num_obs = _header(path, data, values)
    expected = 3 + 4 * num_obs + 9 * num_cameras + 3 * num_points
    if values.size < expected:
        section = _section_of(values.size, num_obs, num_cameras)
        raise BalFormatError(
            path,
            _line_of_token(data, max(values.size - 1, 0)),
            f"file ends after {values.size} numbers; the header ({num_cameras} cameras, {num_points} points, "
            f"{num_obs} observations) needs {expected} (truncated in the {section})",
        )
    if values.size > expected:
        raise BalFormatError(
            path,
            _line_of_token(data, expected),
            f"expected end of file after {expected} numbers for {num_cameras} cameras, {num_points} points and "
            f"{num_obs} observations; found {values.size - expected} more",
        )
    if not np.all(np.isfinite(values)):
        token = int(np.flatnonzero(~np.isfinite(values))[0])
        raise BalFormatError(path, _line_of_token(data, token), f"expected a finite number, found {float(values[token]):g}")
    obs = values[3 : 3 + 4 * num_obs].reshape(num_obs, 4)
    _check_indices(path, data, obs[:, 0], num_cameras, 3, "camera")
    _check_indices(path, data, obs[:, 1], num_points, 4, "point")
    start = 3 + 4 * num_obs
    cameras = values[start : start + 9 * num_cameras].reshape(num_cameras, 9)
    points = values[start + 9 * num_cameras :].reshape(num_points, 3)
    arrays = dict(
        camera_index=obs[:, 0].astype(np.int32),
        point_index=obs[:, 1].astype(np.int32),
        observed=np.ascontiguousarray(obs[:, 2:4]),
        rotation_vectors=np.ascontiguousarray(cameras[:, 0:3]),
        translations=np.ascontiguousarray(cameras[:, 3:6]),
        intrinsics=np.ascontiguousarray(cameras[:, 6:9]),
        points=np.ascontiguousarray(points),
    )
    for array in arrays.values():
        array.setflags(write=False)
    return BalProblem(path=path, **arrays)


def _section_of(count: int, num_obs: int, num_cameras: int) -> str:
    """Name of the section that token number ``count`` falls in (for truncation messages)."""
    if count < 3 + 4 * num_obs:
        return f"observations (record {(count - 3) // 4})"
    if count < 3 + 4 * num_obs + 9 * num_cameras:
        return f"cameras (camera {(count - 3 - 4 * num_obs) // 9})"
    return f"points (point {(count - 3 - 4 * num_obs - 9 * num_cameras) // 3})"
