"""Calibration files: the one reader of a RESULT.json or BUNDLE.json applied to other data.

``dgeo convert --calibration``, ``dgeo georef`` and a bundle's start read a calibration
through :func:`read_calibration_file`: the file is opened and parsed once, and every key
any of them uses (the misalignment and its model, the lever arm, the joint covariance, the
settings it was computed with, its quality verdict, a self-calibrated camera) is checked
there, each wrong one named with the file. Messages name settings, never flags.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from dgeo_graph.errors import InputError
from dgeo_graph.io.bundle_results import CALIBRATION_ORDER
from dgeo_graph.values import finite_numbers, plausible_misalignment

__all__ = ["Calibration", "GnssBiasStrip", "read_calibration_file"]


@dataclass(frozen=True)
class GnssBiasStrip:
    """One entry of BUNDLE.json's ``gnss_bias``: the ``strip`` name, its ``photo_ids`` (None in
    a file that does not list them), the shift [m] (3,) east, north, up, the drift [m/s] (3,)
    or None, ``time_reference_s`` t̄ the drift is counted from (None without drift)."""

    strip: str
    photo_ids: tuple | None
    shift_m: np.ndarray
    shift_std_m: np.ndarray | None
    drift_m_per_s: np.ndarray | None
    time_reference_s: float | None


@dataclass(frozen=True)
class Calibration:
    """A calibration read from a BUNDLE.json or RESULT.json: e [rad] and its model, the lever
    arm l [m] (zeros when the file has none), the 6 x 6 covariance of (e, l) (None when the
    file has no sigmas) and the file's settings; ``lever_arm_source``: ``calibration`` (the
    file's), ``setting`` (setting 'lever_arm',
    :func:`dgeo_graph.project.calibration.georef_calibration`) or ``none`` (a file without
    one, taken as is)."""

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
    #: BUNDLE.json's ``camera`` (None for a file without one)
    camera: dict | None = None
    #: BUNDLE.json's time offset Δt ``latency_s`` [s] and its σ ``latency_std_s`` (None: the
    #: bundle estimated none): the exposure's GNSS/INS time is its stamped time + Δt
    latency_s: float | None = None
    latency_std_s: float | None = None
    #: BUNDLE.json's ``gnss_bias``: one :class:`GnssBiasStrip` per strip (None: none estimated)
    gnss_bias: tuple | None = None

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


def read_calibration_file(path: str) -> Calibration:
    """:class:`Calibration` of a RESULT.json (no lever arm; its misalignment covariance
    alone) or a BUNDLE.json written by dgeo, read once."""
    data = _load(path)
    cameras = data.get("cameras")
    if isinstance(cameras, list) and len(cameras) > 1:  # a rig: its top-level keys are its first camera's only
        ids = ", ".join(str(c.get("id")) for c in cameras if isinstance(c, dict))
        raise InputError(
            f"{path}: the calibration of {len(cameras)} cameras ({ids}); applying it to INS data needs each photo's camera, which this command does not take: "
            "apply one camera's (its 'cameras' entry) to that camera's photos",
            file=path,
            key="calibration",
        )
    e, model = _misalignment(path, data)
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

    def mapping(key):
        return data.get(key) if isinstance(data.get(key), dict) else None

    source = "calibration" if "lever_arm_m" in data else "none"
    latency = _number(path, data, "latency_s")
    latency_std = _number(path, data, "latency_std_s") if latency is not None else None
    return Calibration(
        path,
        np.asarray(e, float),
        model,
        lever,
        cov,
        mapping("settings") or {},
        frozenset(data),
        source,
        mapping("quality"),
        mapping("camera"),
        latency,
        latency_std,
        _gnss_bias(path, data),
    )


def _number(path: str, data: dict, key: str) -> float | None:
    """A finite number under ``key`` (None where the file has no such key, or null)."""
    value = data.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise InputError(f"{path}: key {key!r} must be a finite number (seconds), got {value!r}", file=path, key=key)
    return float(value)


def _triple(entry: dict, name: str, where: str, required: bool = False):
    """Three finite numbers under ``name`` of ``entry`` (None where absent or null, unless required)."""
    if entry.get(name) is None and not required:
        return None
    return np.asarray(finite_numbers(entry.get(name), 3, what=f"{where}{name}'", text=False))


def _gnss_bias(path: str, data: dict) -> tuple | None:
    """BUNDLE.json's ``gnss_bias`` as :class:`GnssBiasStrip` entries (None without the key)."""
    entries = data.get("gnss_bias")
    if entries is None:
        return None
    if not isinstance(entries, list) or not entries or not all(isinstance(g, dict) for g in entries):
        raise InputError(f"{path}: key 'gnss_bias' must be a list of strips (objects with 'strip' and 'shift_m')", file=path, key="gnss_bias")
    out = []
    for k, g in enumerate(entries):
        where = f"{path}: key 'gnss_bias[{k}]."
        strip = g.get("strip")
        if not isinstance(strip, str) or not strip:
            raise InputError(f"{where}strip' must be a non-empty text, got {strip!r}", file=path, key="gnss_bias")
        ids = g.get("photo_ids")
        if ids is not None and (not isinstance(ids, list) or not all(isinstance(i, str) for i in ids)):
            raise InputError(f"{where}photo_ids' must be a list of photo ids (texts)", file=path, key="gnss_bias")
        drift = _triple(g, "drift_m_per_s", where)
        t_ref = g.get("time_reference_s")
        if drift is not None and (isinstance(t_ref, bool) or not isinstance(t_ref, (int, float)) or not np.isfinite(t_ref)):
            raise InputError(f"{where}time_reference_s' must be a finite number of seconds beside a drift, got {t_ref!r}", file=path, key="gnss_bias")
        out.append(
            GnssBiasStrip(
                strip,
                None if ids is None else tuple(ids),
                _triple(g, "shift_m", where, True),
                _triple(g, "shift_std_m", where),
                drift,
                None if drift is None else float(t_ref),
            )
        )
    names = [g.strip for g in out]
    if len(set(names)) != len(names):
        raise InputError(f"{path}: key 'gnss_bias' names a strip twice", file=path, key="gnss_bias")
    return tuple(out)


def _load(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such calibration file", file=path) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not a JSON calibration result ({exc.msg} at line {exc.lineno})", file=path, line=exc.lineno) from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text (UTF-8) file ({exc.reason} at byte {exc.start}); expected a JSON calibration result", file=path) from None
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deep to read; expected a calibration result written by dgeo", file=path) from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder; expected a JSON calibration result", file=path) from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with 'misalignment_deg' and 'misalignment_model'", file=path)
    return data


def _misalignment(path: str, data: dict) -> tuple:
    """(e [rad], model): ``misalignment_rad`` (full precision) where the file has it, checked
    against ``misalignment_deg``."""
    from dgeo_graph.georef.misalignment import MISALIGNMENT_MODELS
    from dgeo_graph.units import to_rad

    for key in ("misalignment_deg", "misalignment_model"):
        if key not in data:
            raise InputError(f"{path}: missing key {key!r} (expected a RESULT.json written by dgeo calibrate)", file=path)
    # JSON (as Python reads it) admits NaN and Infinity: a misalignment must be finite
    e = np.asarray(finite_numbers(data["misalignment_deg"], 3, what=f"{path}: key 'misalignment_deg'"))
    model = data["misalignment_model"]
    if model not in MISALIGNMENT_MODELS:
        raise InputError(f"{path}: key 'misalignment_model' is {model!r}; expected {' or '.join(MISALIGNMENT_MODELS)}", file=path)
    if "misalignment_rad" in data:
        e_rad = np.asarray(finite_numbers(data["misalignment_rad"], 3, what=f"{path}: key 'misalignment_rad'"))
        if np.max(np.abs(e_rad - to_rad(e, "deg"))) > 1e-9:
            raise InputError(f"{path}: keys 'misalignment_rad' and 'misalignment_deg' disagree; expected the same misalignment", file=path)
        return plausible_misalignment(e_rad, path), model
    return plausible_misalignment(to_rad(e, "deg"), path), model
