"""The report's part of a bundle's GNSS/INS parameters (issue 20): BUNDLE.json's ``gnss_bias``
(the GNSS shift and drift per strip, with σ) as a table and a plot of the shifts per strip
(east, north, up with ±1σ error bars, and the drifts where estimated), and the time offset
``latency_s``. Only a file with ``gnss_bias`` or ``latency_s`` has the section; every other
report is as before."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dgeo_graph.report.data import float_or_none, floats_of
from dgeo_graph.report.plot import Plot, figure, style, to_plot
from dgeo_graph.report.text import escape, num, table

__all__ = ["GnssSection", "gnss_of", "gnss_markdown_lines", "gnss_bias_plot", "applied_gnss_rows", "ENU"]

ENU = ("E", "N", "U")


@dataclass(frozen=True)
class GnssSection:
    """``strips``: ((name, photos, shift (3), shift σ (3), drift (3) | None, drift σ (3) | None), ...)
    [m, m/s]; ``strips_rule`` (BUNDLE.json ``gnss_bias_strips``); the time offset
    ``latency_s``, ``latency_std_s`` [s] and ``latency_motion`` (None without one)."""

    strips: tuple = ()
    strips_rule: str | None = None
    latency_s: float | None = None
    latency_std_s: float | None = None
    latency_motion: str | None = None

    @property
    def has_drift(self) -> bool:
        return any(s[4] is not None for s in self.strips)


def gnss_of(payload: dict) -> GnssSection | None:
    """The :class:`GnssSection` of a BUNDLE.json dict (None without ``gnss_bias`` and ``latency_s``)."""
    entries = payload.get("gnss_bias")
    latency = float_or_none(payload.get("latency_s"))
    if not isinstance(entries, list) and latency is None:
        return None
    nan3 = (float("nan"),) * 3
    strips = tuple(
        (
            str(g.get("strip")),
            g.get("photos"),
            floats_of(g.get("shift_m"), 3) or nan3,
            floats_of(g.get("shift_std_m"), 3) or nan3,
            floats_of(g.get("drift_m_per_s"), 3),
            floats_of(g.get("drift_std_m_per_s"), 3),
        )
        for g in (entries if isinstance(entries, list) else ())
        if isinstance(g, dict)
    )
    rule = payload.get("gnss_bias_strips")
    motion = payload.get("latency_motion")
    return GnssSection(
        strips=strips,
        strips_rule=str(rule) if rule is not None else None,
        latency_s=latency,
        latency_std_s=float_or_none(payload.get("latency_std_s")),
        latency_motion=str(motion) if motion is not None else None,
    )


def table_rows(section: GnssSection) -> list:
    """The table's rows (text cells, user strings unescaped): strip, photos, shift E, N, U ± σ
    [m] and, with drifts, drift E, N, U ± σ [mm/s]."""
    rows = []
    for name, photos, shift, std, drift, dstd in section.strips:
        cells = [name, "" if photos is None else str(photos)]
        cells += [f"{num(v, '{:+.4f}')} ± {num(s, '{:.4f}')}" for v, s in zip(shift, std)]
        if section.has_drift:
            d, ds = drift or (None,) * 3, dstd or (None,) * 3
            cells += [f"{num(None if v is None else 1e3 * v, '{:+.3f}')} ± {num(None if s is None else 1e3 * s, '{:.3f}')}" for v, s in zip(d, ds)]
        rows.append(cells)
    return rows


def table_header(section: GnssSection) -> list:
    head = ["strip", "photos", *(f"shift {c} [m]" for c in ENU)]
    return head + ([f"drift {c} [mm/s]" for c in ENU] if section.has_drift else [])


def latency_text(section: GnssSection) -> str | None:
    if section.latency_s is None:
        return None
    std = "" if section.latency_std_s is None else f" ± {1e3 * section.latency_std_s:.3f}"
    return f"{1e3 * section.latency_s:+.3f}{std} ms" + (f" ({section.latency_motion})" if section.latency_motion else "")


def gnss_markdown_lines(section) -> list:
    """The GNSS/INS part of a bundle section (``section.gnss``) as Markdown (none without it)."""
    g = getattr(section, "gnss", None)
    if g is None:
        return []
    lines = []
    if g.strips:
        lines += ["## GNSS shift per strip", ""]
        if g.strips_rule:
            lines += [f"Strips: {escape(g.strips_rule)}.", ""]
        lines += table(table_header(g), [[escape(c) for c in row] for row in table_rows(g)])
    if g.latency_s is not None:
        lines += ["## Time offset", "", f"- Δt (exposure time + Δt = GNSS/INS time): {escape(latency_text(g))}", ""]
    return lines


def gnss_bias_plot(section) -> Plot | None:
    """The GNSS shift per strip, east, north, up, with ±1σ error bars (and the drift [mm/s] per
    strip beside it where estimated); None without shifts."""
    g = getattr(section, "gnss", None)
    if g is None or not g.strips:
        return None
    names = [s[0] for s in g.strips]
    x = np.arange(len(names))
    shift = np.array([s[2] for s in g.strips], float)
    std = np.array([s[3] for s in g.strips], float)
    columns = 2 if g.has_drift else 1
    with style():
        fig = figure(4.2 * columns + 1.0, 6.5)
        axes = np.asarray(fig.subplots(3, columns, sharex=True, squeeze=False))
        panels = [(shift, std, "shift", "m", 1.0)]
        if g.has_drift:
            drift = np.array([s[4] or (np.nan,) * 3 for s in g.strips], float)
            dstd = np.array([s[5] or (np.nan,) * 3 for s in g.strips], float)
            panels.append((drift, dstd, "drift", "mm/s", 1e3))
        for col, (value, sigma, what, unit, factor) in enumerate(panels):
            for k, c in enumerate(ENU):
                ax = axes[k, col]
                ax.axhline(0.0, color="0.6", lw=0.8)
                ax.errorbar(x, factor * value[:, k], yerr=factor * np.nan_to_num(sigma[:, k]), fmt="o", color="#1f77b4", ecolor="0.3", capsize=4)
                ax.set_ylabel(f"{what} {c} [{unit}]")
            axes[2, col].set_xticks(x, names, rotation=30 if len(names) > 6 else 0)
            axes[2, col].set_xlabel("strip")
        fig.suptitle("GNSS " + ("shift and drift" if g.has_drift else "shift") + " per strip (±1σ)")
    caption = "The estimated GNSS shift of each strip along east, north, up of the tangent plane with its ±1σ error bar"
    caption += " (and the drift per second, t counted from the strip's mean exposure time)." if g.has_drift else "."
    return to_plot(fig, "gnss_bias", "GNSS shift per strip", caption)


def applied_gnss_rows(cal: dict) -> list:
    """GEOREF.json's ``calibration.time_offset`` and ``calibration.gnss_bias`` as (label, value)
    rows, where they were applied (none otherwise: a georeferencing without them reads as before)."""
    rows = []
    offset = cal.get("time_offset") if isinstance(cal.get("time_offset"), dict) else {}
    dt = float_or_none(offset.get("latency_s"))
    if offset.get("applied") is True and dt is not None:
        rows.append(("time offset applied", f"{1e3 * dt:+.3f} ms: {offset.get('how')}"))
    bias = cal.get("gnss_bias") if isinstance(cal.get("gnss_bias"), dict) else {}
    if bias.get("applied") is True:
        strips = [s for s in bias.get("strips") or () if isinstance(s, dict)]
        shown = "; ".join(f"{s.get('strip')}: " + ", ".join(num(v, "{:+.3f}") for v in floats_of(s.get("shift_m"), 3) or ()) for s in strips)
        rows.append(("GNSS shifts applied [m] E, N, U", f"{len(strips)} strip(s), matched {bias.get('matched')}; {shown}"))
    return rows
