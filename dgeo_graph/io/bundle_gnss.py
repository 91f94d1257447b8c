"""BUNDLE.json's keys of the GNSS/INS parameters (issue 20): ``gnss_bias`` (the GNSS shift and
drift per strip), ``gnss_bias_strips``, and the time offset's ``latency_s``, ``latency_std_s``,
``latency_correlation_lever_arm``, ``latency_motion`` (docs/files.md), and their summary lines.
"""

from __future__ import annotations

import numpy as np

__all__ = ["gnss_bias_json", "gnss_bias_summary", "latency_json", "latency_summary"]


def gnss_bias_json(groups, bias=None, photo_ids=None) -> list:
    """BUNDLE.json's ``gnss_bias``: per strip (or ``block``) its photos, the GNSS shift [m]
    east, north, up and its σ, the drift [m/s] and its σ (None without drift); with ``bias``
    (the :class:`~dgeo_graph.estimate.bundle.gnss_bias.GnssBias`) and the problem's
    ``photo_ids`` also each strip's ``photo_ids`` and ``time_reference_s`` (t̄_k, the time the
    drift is counted from; None without drift): what ``dgeo georef`` matches its photos by."""

    def triple(v):
        return None if v is None else [float(x) for x in v]

    out = []
    for k, g in enumerate(groups):
        entry = dict(
            strip=g["strip"],
            photos=int(g["photos"]),
            shift_m=triple(g["shift_m"]),
            shift_std_m=triple(g["shift_std_m"]),
            drift_m_per_s=triple(g["drift_m_per_s"]),
            drift_std_m_per_s=triple(g["drift_std_m_per_s"]),
        )
        if bias is not None:
            rows = np.flatnonzero(bias.group_of() == k)
            entry["photo_ids"] = [str(photo_ids[i]) for i in rows]
            entry["time_reference_s"] = None if g["drift_m_per_s"] is None else float(np.mean(np.asarray(bias.time, float)[rows]))
        out.append(entry)
    return out


def gnss_bias_summary(report: dict) -> str:
    """The summary's lines of BUNDLE.json's ``gnss_bias``: the strips and each shift ± σ."""
    lines = [f"GNSS bias: {report['gnss_bias_strips']}"]
    for g in report["gnss_bias"]:
        shift = ", ".join(f"{v:+.3f} ± {s:.3f}" for v, s in zip(g["shift_m"], g["shift_std_m"]))
        drift = (
            ""
            if g["drift_m_per_s"] is None
            else "; drift E, N, U [mm/s] " + ", ".join(f"{1e3 * v:+.2f} ± {1e3 * s:.2f}" for v, s in zip(g["drift_m_per_s"], g["drift_std_m_per_s"]))
        )
        where = "block" if g["strip"] == "block" and len(report["gnss_bias"]) == 1 else f"strip {g['strip']}"
        lines.append(f"  {where} ({g['photos']} photos): shift E, N, U [m] {shift}{drift}")
    return "\n".join(lines)


def latency_json(latency: dict, source: str) -> dict:
    """BUNDLE.json's time offset keys: ``latency_s`` (exposure time + Δt is the GNSS/INS time of
    the exposure), ``latency_std_s`` (a priori σ), ``latency_correlation_lever_arm`` [l_x, l_y,
    l_z] (null with a fixed lever arm) and ``latency_motion`` (where the velocities came from)."""
    corr = latency["correlation_lever_arm"]
    return dict(
        latency_s=float(latency["latency_s"]),
        latency_std_s=float(latency["latency_std_s"]),
        latency_correlation_lever_arm=None if corr is None else [float(c) for c in corr],
        latency_motion=source,
    )


def latency_summary(report: dict) -> str:
    """The summary's line of BUNDLE.json's time offset."""
    corr = report["latency_correlation_lever_arm"]
    tail = "" if corr is None else "; correlation with l_x, l_y, l_z " + ", ".join(f"{c:+.2f}" for c in corr)
    return f"time offset {1e3 * report['latency_s']:+.3f} ± {1e3 * report['latency_std_s']:.3f} ms ({report['latency_motion']}){tail}"
