"""Typed records: what the readers produce and the estimators consume.

Units and frames are resolved on reading: angles are radians, positions are kept as read
(in the columns of their CRS) *and* as geodetic lat, lon [rad], ellipsoidal height [m] on
the CRS's own ellipsoid. Frames and names: :mod:`dgeo_graph.geometry.rotations`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import DataError
from dgeo_graph.geometry.crs import PositionCRS


@dataclass(frozen=True)
class InsRecords:
    """INS (or trajectory-interpolated) data per photo or epoch.

    ``roll``, ``pitch``, ``heading`` [rad] (ARINC 705, true heading); ``lat``, ``lon`` [rad],
    ``height`` [m, ellipsoidal]; ``positions`` (N, 3) as read, in ``position_crs``'s
    columns; ``sigma`` (N, 3) [rad] roll/pitch/heading standard deviations or None;
    ``time`` (N,) [s] or None; ``cov`` (N, 3, 3) [rad²] the roll/pitch/heading covariance
    when it is known in full (an orientation given as another system's angles), else None
    (then ``sigma`` is the square root of its diagonal).
    """

    ids: tuple
    roll: np.ndarray
    pitch: np.ndarray
    heading: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    height: np.ndarray
    positions: np.ndarray
    position_crs: PositionCRS
    source: str = "<memory>"
    sigma: np.ndarray | None = None
    time: np.ndarray | None = None
    cov: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, index) -> InsRecords:
        index = np.asarray(index, dtype=int)

        def pick(a):
            return None if a is None else np.asarray(a)[index]

        return InsRecords(
            ids=tuple(self.ids[i] for i in index),
            roll=self.roll[index],
            pitch=self.pitch[index],
            heading=self.heading[index],
            lat=self.lat[index],
            lon=self.lon[index],
            height=self.height[index],
            positions=self.positions[index],
            position_crs=self.position_crs,
            source=self.source,
            sigma=pick(self.sigma),
            time=pick(self.time),
            cov=pick(self.cov),
        )


@dataclass(frozen=True)
class PhotoRecords:
    """Photogrammetric angles per photo (from a bundle adjustment).

    ``phi``, ``omega``, ``kappa`` [rad] in the convention the caller names; ``sigma``
    (N, 3) [rad] phi/omega/kappa standard deviations or None; ``cov`` (N, 3, 3) [rad^2]
    or None (a bundle's covariance, in (phi, omega, kappa) order).
    """

    ids: tuple
    phi: np.ndarray
    omega: np.ndarray
    kappa: np.ndarray
    source: str = "<memory>"
    sigma: np.ndarray | None = None
    cov: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def angles(self) -> np.ndarray:
        return np.stack([self.phi, self.omega, self.kappa], axis=-1)

    def take(self, index) -> PhotoRecords:
        index = np.asarray(index, dtype=int)
        return PhotoRecords(
            ids=tuple(self.ids[i] for i in index),
            phi=self.phi[index],
            omega=self.omega[index],
            kappa=self.kappa[index],
            source=self.source,
            sigma=None if self.sigma is None else self.sigma[index],
            cov=None if self.cov is None else self.cov[index],
        )


@dataclass(frozen=True)
class IdMatch:
    """The photos present in both an INS and a photo file (:func:`match_records`):
    ``ins_index``, ``photo_index`` (K,) pair them in photo order; ``ins_unused``: the ids of
    the INS records without a photo (INS order: a whole flight's INS file holds the
    exposures an aerotriangulation did not orient); ``photos_without_ins``: the ids of the
    photos without an INS record (photo order), which are not used."""

    ins_index: np.ndarray
    photo_index: np.ndarray
    ins_unused: tuple = ()
    photos_without_ins: tuple = ()


def mismatch_message(ins: InsRecords, photo: PhotoRecords, only_photo, only_ins) -> str:
    """'photo id(s) ... of PHOTO are not in INS; INS id(s) ... of INS are not in PHOTO'
    (the parts that apply)."""
    parts = []
    if only_photo:
        parts.append(f"photo id(s) {_list(only_photo)} of {photo.source} are not in {ins.source}")
    if only_ins:
        parts.append(f"INS id(s) {_list(only_ins)} of {ins.source} are not in {photo.source}")
    return "; ".join(parts)


def match_records(ins: InsRecords, photo: PhotoRecords, require_all_ins: bool = False) -> IdMatch:
    """Pair the photos with their INS records by id, in photo order (:class:`IdMatch`).

    INS records without a photo are left out and counted; photos without an INS record
    are left out and named (the caller warns of them). ``require_all_ins``: an id in one
    file but not the other is a DataError naming them (key ``require_all_ins``).
    """
    where_ins = {pid: i for i, pid in enumerate(ins.ids)}
    where_photo = {pid: i for i, pid in enumerate(photo.ids)}
    only_photo = [pid for pid in photo.ids if pid not in where_ins]
    only_ins = [pid for pid in ins.ids if pid not in where_photo]
    if require_all_ins and (only_photo or only_ins):
        message = mismatch_message(ins, photo, only_photo, only_ins)
        raise DataError(f"{message} (setting 'require_all_ins': every photo needs an INS record and every INS record a photo)", key="require_all_ins")
    photo_index = np.array([i for i, pid in enumerate(photo.ids) if pid in where_ins], dtype=int)
    ins_index = np.array([where_ins[photo.ids[i]] for i in photo_index], dtype=int)
    return IdMatch(ins_index, photo_index, tuple(only_ins), tuple(only_photo))


def match_ids(ins: InsRecords, photo: PhotoRecords):
    """Indices (ins_index, photo_index) pairing the photos present in both, in photo order.

    Ids present in one file but not the other are an error naming them (the strict form of
    :func:`match_records`).
    """
    where_ins = {pid: i for i, pid in enumerate(ins.ids)}
    where_photo = {pid: i for i, pid in enumerate(photo.ids)}
    only_photo = [pid for pid in photo.ids if pid not in where_ins]
    only_ins = [pid for pid in ins.ids if pid not in where_photo]
    if only_photo or only_ins:
        raise DataError(mismatch_message(ins, photo, only_photo, only_ins))
    photo_index = np.arange(len(photo.ids))
    ins_index = np.array([where_ins[pid] for pid in photo.ids], dtype=int)
    return ins_index, photo_index


def _list(items, limit: int = 5) -> str:
    shown = ", ".join(repr(x) for x in items[:limit])
    return shown + (f" and {len(items) - limit} more" if len(items) > limit else "")
