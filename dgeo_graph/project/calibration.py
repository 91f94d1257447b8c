"""Calibrations read for direct georeferencing (a BUNDLE.json or a RESULT.json) and what
``dgeo convert`` makes of one: the lever arm (projection centres, not INS reference points)
and the camera's mounting. Messages name settings, never flags.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.project import inputs
from dgeo_graph.project.settings import Settings

__all__ = ["Calibration", "read_bundle_calibration", "convert_lever_arm_and_mounting", "mounted_eo", "eo_at_projection_centres", "write_centres_eo_csv"]


@dataclass(frozen=True)
class Calibration:
    """A calibration read from a BUNDLE.json or RESULT.json: e [rad] and its model, the lever
    arm l [m] (zeros when the file has none), the 6 x 6 covariance of (e, l) (None when the
    file has no sigmas) and the file's settings."""

    path: str
    misalignment: np.ndarray
    model: str
    lever_arm: np.ndarray
    covariance: np.ndarray | None
    settings: dict
    raw_keys: frozenset = frozenset()

    def as_dict(self) -> dict:
        """GEOREF.json's ``calibration``; with a covariance also the σ of e [deg] and l [m]
        and ``covariance`` {order, matrix} (6 x 6 of e [rad], l [m], as BUNDLE.json's
        ``calibration_covariance``)."""
        from dgeo_graph.io.bundle_results import CALIBRATION_ORDER

        out = {
            "file": self.path,
            "misalignment_deg": np.degrees(self.misalignment),
            "misalignment_model": self.model,
            "lever_arm_m": self.lever_arm,
            "covariance_used": self.covariance is not None,
        }
        if self.covariance is not None:
            std = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
            out.update(
                misalignment_std_deg=np.degrees(std[:3]), lever_arm_std_m=std[3:], covariance={"order": list(CALIBRATION_ORDER), "matrix": self.covariance}
            )
        return out


def read_bundle_calibration(path: str) -> Calibration:
    """:class:`Calibration` of a BUNDLE.json (or a RESULT.json: no lever arm; its
    misalignment covariance alone)."""
    import json

    from dgeo_graph.values import finite_numbers

    e, model = inputs.read_calibration(path)
    with open(path) as fh:
        data = json.load(fh)
    lever = np.zeros(3)
    if "lever_arm_m" in data:
        lever = np.asarray(finite_numbers(data["lever_arm_m"], 3, what=f"{path}: key 'lever_arm_m'"))
    cov = None
    joint = data.get("calibration_covariance")
    try:
        if isinstance(joint, dict):
            cov = np.asarray(joint["matrix"], dtype=float).reshape(6, 6)
        elif "misalignment_cov_deg2" in data:
            cov = np.zeros((6, 6))
            cov[:3, :3] = np.radians(np.radians(np.asarray(data["misalignment_cov_deg2"], dtype=float).reshape(3, 3)))
    except (TypeError, ValueError, KeyError):
        raise InputError(f"{path}: key 'calibration_covariance' must hold a 6 x 6 'matrix' of numbers", file=path) from None
    if cov is not None and not np.all(np.isfinite(cov)):
        raise InputError(f"{path}: the calibration covariance has non-finite entries", file=path)
    settings = data.get("settings") if isinstance(data.get("settings"), dict) else {}
    return Calibration(path, np.asarray(e, float), model, lever, cov, settings, frozenset(data))


def convert_lever_arm_and_mounting(settings: Settings) -> tuple:
    """(lever arm [m] or None, mounting [deg]) of ``dgeo convert``: from setting 'lever_arm'
    or the calibration's ``lever_arm_m`` (not both), and from setting 'mounting' or the
    calibration's ``settings.mounting_deg`` (they must agree)."""
    lever, mounting = settings.lever_arm, int(settings.mounting)
    if settings.calibration is None:
        return (None if lever is None else np.asarray(lever, float)), mounting
    cal = read_bundle_calibration(settings.calibration)
    if "lever_arm_m" in cal.raw_keys:
        if lever is not None:
            raise InputError(f"give either setting 'lever_arm' or setting 'calibration' ({settings.calibration} has a lever arm), not both", key="lever_arm")
        lever = cal.lever_arm
    own = cal.settings.get("mounting_deg")
    if own is not None:
        if "mounting" in settings.given and int(own) != mounting:
            raise InputError(f"{settings.calibration}: the calibration is for mounting {own}, setting 'mounting' is {mounting}", key="mounting")
        mounting = int(own)
    return (None if lever is None else np.asarray(lever, float)), mounting


def mounted_eo(eo, mounting: int):
    """``eo`` (:class:`~dgeo_graph.georef.eo.ExteriorOrientation`) for a camera turned by
    ``mounting`` degrees: image_from_object = image_from_body(m) @ (T_b^B)^T @ image_from_object."""
    from dgeo_graph.georef.camera import image_from_body

    if not mounting:
        return eo
    t = np.asarray(eo.convention.image_from_body, float)
    turn = image_from_body(t, mounting) @ t.T
    phi, omega, kappa = eo.convention.angles(turn @ eo.image_from_object)
    return dataclasses.replace(eo, phi=phi, omega=omega, kappa=kappa)


def eo_at_projection_centres(eo, lever_arm):
    """``eo`` with its positions moved from the INS/GNSS reference points to the projection
    centres, X_pc = X_ref + object_from_body @ l (through ECEF: exact, any CRS)."""
    from dgeo_graph.geometry.geodesy import apply_lever_arm
    from dgeo_graph.geometry.rotations import nav_from_body

    ins = eo.ins
    pcrs = ins.position_crs
    lat, lon, h = apply_lever_arm(ins.lat, ins.lon, ins.height, nav_from_body(ins.roll, ins.pitch, ins.heading), lever_arm, pcrs.ellipsoid)
    positions = np.stack(pcrs.positions_from_geodetic(lat, lon, h), axis=-1)
    return dataclasses.replace(eo, ins=dataclasses.replace(ins, lat=np.asarray(lat), lon=np.asarray(lon), height=np.asarray(h), positions=positions))


def write_centres_eo_csv(path, eo, angle_unit: str, lever_arm) -> None:
    """The EO CSV of ``dgeo convert`` whose positions are projection centres (one comment line says so)."""
    from dgeo_graph.io.bundle_results import AdjustedEO, write_eo_table

    adj = AdjustedEO(
        tuple(eo.ids),
        np.asarray(eo.ins.positions, float),
        np.asarray(eo.ins.positions, float),
        eo.angles,
        np.zeros_like(eo.angles),
        eo.ins.position_crs.position_columns,
        tuple(eo.convention.angle_names),
        eo.frame_name,
        angle_unit,
        eo.convention.name,
        eo.ins.position_crs.name,
    )
    write_eo_table(path, adj, lever_arm=lever_arm)
