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

__all__ = [
    "Calibration",
    "read_bundle_calibration",
    "georef_calibration",
    "plausibility_warnings",
    "convert_plausibility",
    "bundle_start_warnings",
    "convert_lever_arm_and_mounting",
    "mounted_eo",
    "eo_at_projection_centres",
    "write_centres_eo_csv",
    "check_calibration",
    "self_calibrated_camera_warnings",
    "quality_of_file",
    "refuse_failed_calibration",
]


@dataclass(frozen=True)
class Calibration:
    """A calibration read from a BUNDLE.json or RESULT.json: e [rad] and its model, the lever
    arm l [m] (zeros when the file has none), the 6 x 6 covariance of (e, l) (None when the
    file has no sigmas) and the file's settings; ``lever_arm_source``: ``calibration`` (the
    file's), ``setting`` (setting 'lever_arm', :func:`georef_calibration`) or ``none`` (a
    file without one, taken as is)."""

    path: str
    misalignment: np.ndarray
    model: str
    lever_arm: np.ndarray
    covariance: np.ndarray | None
    settings: dict
    raw_keys: frozenset = frozenset()
    lever_arm_source: str = "calibration"
    #: the file's ``quality`` verdict (None for a file written before dgeo recorded one)
    quality: dict | None = None

    @property
    def has_lever_arm(self) -> bool:
        """The file holds a lever arm (a BUNDLE.json; a RESULT.json has none)."""
        return "lever_arm_m" in self.raw_keys

    @property
    def lever_arm_std(self) -> np.ndarray:
        """σ (3,) [m] of the lever arm in the error budget (zeros: taken as exact)."""
        if self.covariance is None:
            return np.zeros(3)
        return np.sqrt(np.clip(np.diag(self.covariance)[3:], 0.0, None))

    def as_dict(self) -> dict:
        """GEOREF.json's ``calibration``: the lever arm used, its ``lever_arm_source``, its σ
        ``lever_arm_std_m`` and ``lever_arm_taken_as_exact`` (σ 0 in the error budget); with
        a covariance also the σ of e [deg] and ``covariance`` {order, matrix} (6 x 6 of e
        [rad], l [m], as BUNDLE.json's ``calibration_covariance``)."""
        from dgeo_graph.io.bundle_results import CALIBRATION_ORDER

        out = {
            "file": self.path,
            "misalignment_deg": np.degrees(self.misalignment),
            "misalignment_model": self.model,
            "lever_arm_m": self.lever_arm,
            "lever_arm_source": self.lever_arm_source,
            "lever_arm_std_m": self.lever_arm_std,
            "lever_arm_taken_as_exact": not bool(np.any(self.lever_arm_std > 0)),
            "covariance_used": self.covariance is not None,
        }
        if self.covariance is not None:
            std = np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))
            out.update(misalignment_std_deg=np.degrees(std[:3]), covariance={"order": list(CALIBRATION_ORDER), "matrix": self.covariance})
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
    quality = data.get("quality") if isinstance(data.get("quality"), dict) else None
    return Calibration(path, np.asarray(e, float), model, lever, cov, settings, frozenset(data), "calibration" if "lever_arm_m" in data else "none", quality)


def _fmt(values) -> str:
    return ",".join(f"{float(v):.6g}" for v in values)


def georef_calibration(settings: Settings) -> Calibration:
    """The calibration ``dgeo georef`` applies: setting 'calibration' with the lever arm it
    holds (a BUNDLE.json: its covariance gives the σ), or, for one without (a RESULT.json),
    setting 'lever_arm' [m] with setting 'lever_arm_sigma' [m] as the σ of the error budget
    (not given: 0, the lever arm taken as exact). A calibration without a lever arm and no
    setting 'lever_arm' is refused (an unstated lever arm is no zero one), and so is setting
    'lever_arm' or 'lever_arm_sigma' beside a calibration that has one (its lever arm was
    estimated together with its misalignment: give one source)."""
    cal = read_bundle_calibration(settings.calibration)
    refuse_failed_calibration(settings.calibration, cal.quality)
    given, sigma = settings.lever_arm, settings.lever_arm_sigma

    def where(key):
        return "" if key in settings.flags else f" ({key!r} in the project file)"

    if sigma is not None and not all(v >= 0 for v in sigma):
        raise InputError(f"setting 'lever_arm_sigma': standard deviations must be >= 0 m (0: exact), got {_fmt(sigma)}", key="lever_arm_sigma")
    if cal.has_lever_arm:
        for key, value in (("lever_arm", given), ("lever_arm_sigma", sigma)):
            if value is not None:
                raise InputError(
                    f"setting {key!r}{where(key)} = {_fmt(value)} beside setting 'calibration': {cal.path} has a lever arm "
                    f"(l = {_fmt(cal.lever_arm)} m, estimated with its misalignment, its σ in its covariance); give one of them, not both",
                    key=key,
                )
        return cal
    if given is None:
        raise InputError(
            f"{cal.path} has no lever arm (a RESULT.json calibrates the misalignment only): give setting 'lever_arm' = X,Y,Z "
            "[m, INS body frame, reference point -> projection centre] (and setting 'lever_arm_sigma' for its σ), "
            "or setting 'lever_arm' = 0,0,0 if it is truly zero or already applied to the positions",
            key="lever_arm",
        )
    variance = np.square(np.zeros(3) if sigma is None else np.asarray(sigma, float))
    cov = cal.covariance
    if cov is not None or np.any(variance > 0):
        cov = np.zeros((6, 6)) if cov is None else np.array(cov, float)
        cov[3:, :], cov[:, 3:] = 0.0, 0.0
        cov[3:, 3:] = np.diag(variance)
    return dataclasses.replace(cal, lever_arm=np.asarray(given, float), covariance=cov, lever_arm_source="setting")


def plausibility_warnings(
    misalignment=None, misalignment_source: str = "", lever_arm=None, lever_arm_source: str = "", *, convention=None, mounting=None
) -> tuple:
    """The warnings of a misalignment e [rad] and a lever arm l [m] that a user gives (a
    setting, a calibration file, a bundle's start value): e beyond the mounting's
    neighbourhood, l longer than any installation's
    (:func:`~dgeo_graph.estimate.result.misalignment_size_warning`,
    :func:`~dgeo_graph.estimate.result.lever_arm_warning`); None skips either."""
    from dgeo_graph.estimate.result import lever_arm_warning, misalignment_size_warning

    found = []
    if misalignment is not None:
        t = None if convention is None else convention.image_from_body
        found.append(misalignment_size_warning(misalignment, misalignment_source, image_from_body=t, mounting_deg=mounting))
    if lever_arm is not None:
        found.append(lever_arm_warning(lever_arm, lever_arm_source))
    return tuple(w for w in found if w)


def convert_plausibility(settings: Settings, misalignment, lever_arm, mounting: int, convention) -> tuple:
    """:func:`plausibility_warnings` of ``dgeo convert``'s misalignment and lever arm, each
    named by its source (the setting, or the calibration file)."""
    e_source = "setting 'misalignment'" if settings.misalignment is not None else f"{settings.calibration}"
    l_source = "setting 'lever_arm'" if settings.lever_arm is not None else f"{settings.calibration}"
    verdict = ()
    if settings.calibration is not None and settings.misalignment is None:
        verdict = refuse_failed_calibration(settings.calibration)
    return verdict + plausibility_warnings(misalignment, e_source, lever_arm, l_source, convention=convention, mounting=mounting)


def refuse_failed_calibration(path, quality: dict | None = None) -> tuple:
    """A calibration file whose quality verdict is ``failed`` is refused (it is no solution:
    it was written for diagnosis); a ``suspect`` one gives a warning with its first reason; ()
    for an ok one or a file written before dgeo recorded a verdict."""
    q = quality_of_file(path) if quality is None else quality
    if q is None or q.get("status") not in ("suspect", "failed"):
        return ()
    reasons = [str(r) for r in q.get("reasons") or ()]
    first = f": {reasons[0]}" if reasons else ""
    if q["status"] == "failed":
        raise InputError(f"{path}: the calibration failed its quality check{first}; it must not be applied (it was written for diagnosis)", file=str(path))
    more = f" (and {len(reasons) - 1} more reason(s))" if len(reasons) > 1 else ""
    return (f"{path}: the calibration is suspect{first}{more}; what is computed with it inherits that",)


def bundle_start_warnings(settings: Settings, convention) -> tuple:
    """:func:`plausibility_warnings` of the misalignment and lever arm a user gives the bundle
    (setting 'misalignment', setting 'lever_arm': its start values, or its fixed ones where
    setting 'estimate' leaves them out)."""
    from dgeo_graph.units import to_rad

    def role(name):
        return "the bundle's start value" if name in settings.estimate else "held fixed: not estimated"

    e = None if settings.misalignment is None else to_rad(np.asarray(settings.misalignment, float), settings.misalignment_unit)
    return plausibility_warnings(
        e,
        f"setting 'misalignment' ({role('misalignment')})",
        settings.lever_arm,
        f"setting 'lever_arm' ({role('lever-arm')})",
        convention=convention,
        mounting=int(settings.mounting),
    )


def convert_lever_arm_and_mounting(settings: Settings) -> tuple:
    """(lever arm [m] or None, mounting [deg]) of ``dgeo convert``: from setting 'lever_arm'
    or the calibration's ``lever_arm_m`` (not both), and from setting 'mounting' or the
    calibration's ``settings.mounting_deg`` (they must agree)."""
    lever, mounting = settings.lever_arm, int(settings.mounting)
    if settings.calibration is None:
        return (None if lever is None else np.asarray(lever, float)), mounting
    cal = read_bundle_calibration(settings.calibration)
    if cal.has_lever_arm:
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


def self_calibrated_camera_warnings(block, path) -> list:
    """A warning when the calibration self-calibrated the camera (BUNDLE.json ``camera.estimated``)
    and this block's camera differs from it: direct georeferencing uses the block's camera."""
    import json

    from dgeo_graph.io.bundle_results import CAMERA_KEYS

    with open(path) as fh:
        cam = json.load(fh).get("camera")
    if not isinstance(cam, dict) or not cam.get("estimated"):
        return []
    ours = {"focal_px": block.camera.focal, "cx_px": block.camera.cx, "cy_px": block.camera.cy, "k1": block.camera.k1, "k2": block.camera.k2}
    ours.update(p1=block.camera.p1, p2=block.camera.p2)
    differ = [k for k in cam["estimated"] if k in CAMERA_KEYS.values() and not abs(float(cam[k]) - float(ours[k])) <= 1e-6 * max(1.0, abs(float(cam[k])))]
    if not differ:
        return []
    shown = ", ".join(f"{k} {float(cam[k]):.6g} (block {float(ours[k]):.6g})" for k in differ)
    return [f"{path}: the calibration self-calibrated the camera and this block's setting 'camera' differs in {shown}; the block's camera is used"]


def check_calibration(block, cal) -> list:
    """The calibration must be for this system and mounting; a first-order e is applied as
    the exact rotation (they differ by O(|e|^2)): a warning says so."""
    s = cal.settings
    for key, ours in (("system", block.convention.name), ("mounting_deg", block.mounting)):
        if key in s and s[key] is not None and s[key] != ours:
            name = "system" if key == "system" else "mounting"
            raise InputError(
                f"{block.settings.calibration}: the calibration is for {key.split('_')[0]} {s[key]!r}, this block's setting {name!r} is {ours!r}", key=name
            )
    if cal.model != "exact":
        return [f"{block.settings.calibration}: a {cal.model} misalignment, applied as the exact rotation (difference O(|e|^2))"]
    return []


def quality_of_file(path) -> dict | None:
    """The ``quality`` dict of a result file (None for a file written before dgeo recorded one,
    or a file that is no JSON object: its reader says what is wrong with it)."""
    import json

    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    q = data.get("quality") if isinstance(data, dict) else None
    return q if isinstance(q, dict) else None
