"""The one result object every calibration estimator returns, and its JSON form.

Angles are radians inside; :meth:`CalibrationResult.to_json` writes degrees and gon with
the unit in every key. Residuals follow the paper's Table 5 sign: delta = photogrammetric
angle - angle computed from the INS with the adjusted misalignment, wrapped to
(-200, 200] gon, in the convention's angle order (phi, omega, kappa; or yaw, pitch, roll).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from dgeo_graph.units import from_rad


def residual_std(residuals) -> np.ndarray:
    """Per-angle standard deviation sqrt(sum delta^2 / (n - 1)) of (N, 3) residuals.

    Each angle type carries one of the three unknowns, so its residuals lose one degree of
    freedom (n - 1); this is how the paper's 'Std.dev. (phi, omega, kappa)' row is read here.
    """
    r = np.asarray(residuals, dtype=float)
    n = r.shape[0]
    if n < 2:
        return np.full(3, np.nan)
    return np.sqrt(np.sum(r * r, axis=0) / (n - 1))


@dataclass(frozen=True)
class CalibrationResult:
    """Estimate, covariance, residuals, statistics and provenance of one calibration."""

    method: str
    misalignment_model: str
    misalignment: np.ndarray  # (3,) rad, (e_x, e_y, e_z)
    misalignment_cov: np.ndarray  # (3, 3) rad^2
    s0: float
    photo_ids: tuple
    residuals: np.ndarray  # (N, 3) rad, (dphi, domega, dkappa), paper sign
    settings: dict = field(default_factory=dict)  # system, frame, origin, units, sigmas ...
    iterations: int | None = None
    converged: bool | None = None
    blunders: tuple = ()
    extra: dict = field(default_factory=dict)

    @property
    def misalignment_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.misalignment_cov))

    @property
    def misalignment_corr(self) -> np.ndarray:
        s = self.misalignment_std
        return self.misalignment_cov / np.outer(s, s)

    @property
    def residual_std(self) -> np.ndarray:
        return residual_std(self.residuals)

    def to_json(self) -> dict:
        def lst(a):
            return [float(x) for x in np.asarray(a, dtype=float).ravel()]

        def mat(a):
            return [lst(row) for row in np.asarray(a, dtype=float)]

        out = {
            "method": self.method,
            "misalignment_model": self.misalignment_model,
            "misalignment_deg": lst(from_rad(self.misalignment, "deg")),
            "misalignment_gon": lst(from_rad(self.misalignment, "gon")),
            "misalignment_rad": lst(self.misalignment),
            "misalignment_std_deg": lst(from_rad(self.misalignment_std, "deg")),
            "misalignment_std_gon": lst(from_rad(self.misalignment_std, "gon")),
            "misalignment_cov_deg2": mat(np.degrees(np.degrees(self.misalignment_cov))),
            "misalignment_corr": mat(self.misalignment_corr),
            "s0": float(self.s0),
            "residual_std_gon": lst(from_rad(self.residual_std, "gon")),
            "n_photos": len(self.photo_ids),
            "photos": [
                {"id": pid, "residual_gon": lst(from_rad(r, "gon"))} for pid, r in zip(self.photo_ids, self.residuals)
            ],
            "settings": _jsonable(self.settings),
        }
        if self.iterations is not None:
            out["iterations"] = int(self.iterations)
        if self.converged is not None:
            out["converged"] = bool(self.converged)
        if self.method != "linear" or self.blunders:
            out["blunders"] = list(self.blunders)
        for key, value in self.extra.items():
            out[key] = value
        return _jsonable(out)  # NaN (e.g. no redundancy) becomes null: always valid JSON


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    return value


def write_json_atomic(path, payload: dict) -> None:
    """Write JSON to ``path`` through a temporary file in the same folder: never half-written
    (:func:`dgeo_graph.io.atomic_writer`: folder check, no device replaced, umask, cleanup)."""
    from dgeo_graph.io.tables import atomic_writer  # io does not import this module: no cycle

    with atomic_writer(path) as fh:
        json.dump(_jsonable(payload), fh, indent=2)
        fh.write("\n")
