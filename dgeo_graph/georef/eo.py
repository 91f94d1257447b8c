"""Direct georeferencing: exterior orientation of every photo from INS records (paper §4-5).

:func:`exterior_orientation` runs the chain for N photos or trajectory epochs and returns
an :class:`ExteriorOrientation` that writers (EO CSV, tool exports) consume. Frames and
names: :mod:`dgeo_graph.geometry.rotations`; object frames: :mod:`dgeo_graph.geometry.frames`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph import conventions as _conventions
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.geometry.frames import ObjectFrame, make_object_frame
from dgeo_graph.georef import chain
from dgeo_graph.georef.origin import check_frame, default_frame, resolve_origin
from dgeo_graph.records import InsRecords


def _ids_at(ids, indices, limit: int = 5) -> str:
    shown = ", ".join(repr(ids[int(i)]) for i in indices[:limit])
    return shown + (f" and {len(indices) - limit} more" if len(indices) > limit else "")


@dataclass(frozen=True)
class ExteriorOrientation:
    """Per-photo position and attitude in a bundle system's convention.

    ``phi``, ``omega``, ``kappa`` [rad] in ``convention``, of ``image_from_object`` in the
    object frame ``frame`` (``frame_name``); the INS attitude ``nav_from_body`` (N, 3, 3) and
    ``object_from_nav`` (N, 3, 3) it came from; the misalignment [rad] applied (or None)
    with its model; positions as read (``ins.positions``) and geodetic (``ins.lat`` ...).
    """

    ins: InsRecords
    convention: _conventions.PhotoConvention
    frame_name: str
    frame: ObjectFrame
    origin_geodetic: tuple
    phi: np.ndarray
    omega: np.ndarray
    kappa: np.ndarray
    misalignment: np.ndarray | None
    misalignment_model: str

    @property
    def ids(self) -> tuple:
        return self.ins.ids

    @property
    def angles(self) -> np.ndarray:
        return np.stack([self.phi, self.omega, self.kappa], axis=-1)

    @property
    def image_from_object(self) -> np.ndarray:
        """C_E^B (N, 3, 3), rebuilt from the angles (orthonormal)."""
        return self.convention.image_from_object(self.phi, self.omega, self.kappa)

    @property
    def camera_body_from_nav(self) -> np.ndarray:
        """The camera's body axes (x forward, y right, z down) from nav: R(e) @ body_from_nav."""
        body_from_nav = np.swapaxes(chain.nav_from_body(self.ins.roll, self.ins.pitch, self.ins.heading), -1, -2)
        if self.misalignment is None:
            return body_from_nav
        return chain.misalignment_matrix(self.misalignment, self.misalignment_model) @ body_from_nav


def exterior_orientation(
    ins: InsRecords,
    system: str,
    frame: str | None = None,
    origin=None,
    misalignment=None,
    misalignment_model: str = "exact",
) -> ExteriorOrientation:
    """INS angles + positions of N photos -> phi, omega, kappa of ``system`` in ``frame``
    (default: the convention's own frame, ``local-level`` for yaw/pitch/roll, else ``tangent``).

    ``origin``: P0 in the position CRS's columns (default: the block centre);
    ``misalignment`` e [rad] with its ``misalignment_model`` (``exact`` or ``first-order``).
    """
    conv = _conventions.get_any(system) if isinstance(system, str) else system
    frame = default_frame(conv, frame)
    check_frame(conv, frame, origin)
    if misalignment_model not in chain.MISALIGNMENT_MODELS:
        raise ValueError(f"unknown misalignment model {misalignment_model!r}; expected one of {', '.join(chain.MISALIGNMENT_MODELS)}")
    origin_geodetic = resolve_origin(ins, origin)
    object_frame = make_object_frame(frame, ins.position_crs, origin_geodetic)
    e = None if misalignment is None else np.asarray(misalignment, dtype=float).reshape(3)
    try:
        phi, omega, kappa = chain.photo_angles_from_ins(ins.roll, ins.pitch, ins.heading, ins.lat, ins.lon, object_frame, conv, e, misalignment_model)
    except SingularAttitudeError as exc:
        raise SingularAttitudeError(
            f"{ins.source}: {conv.name} angles are singular (gimbal lock) for photo id(s) {_ids_at(ins.ids, exc.indices)}",
            exc.indices,
        ) from None
    return ExteriorOrientation(
        ins=ins,
        convention=conv,
        frame_name=frame,
        frame=object_frame,
        origin_geodetic=origin_geodetic,
        phi=phi,
        omega=omega,
        kappa=kappa,
        misalignment=e,
        misalignment_model=misalignment_model,
    )
