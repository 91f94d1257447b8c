"""The HTML page: a Jinja2 template (``templates/``) filled from a
:class:`~dgeo_graph.report.data.Report` and its plots.

Autoescaping is on for every template, so each user string (photo ids, paths, CRS names,
error messages) is data on the page, never markup; the page carries a Content Security
Policy that allows no script and no network (images only as ``data:`` URIs), so it views
the same offline as on a server.
"""

from __future__ import annotations

import math

from dgeo_graph.report.bundle import ASPRS_MIN_CHECK_POINTS, asprs_rows
from dgeo_graph.report.bundle_gnss import latency_text, table_header, table_rows
from dgeo_graph.report.data import COMPONENTS, worst_photos
from dgeo_graph.report.text import num

#: per-method statistics rows of the estimate section: (Estimate field, label, format)
STAT_ROWS = (
    ("residual_std_gon", "residual std {angles} [gon]", "{:.5f}"),
    ("residual_rms_gon", "residual RMS {angles} [gon]", "{:.5f}"),
    ("residual_max_abs_gon", "residual max |δ| {angles} [gon]", "{:.5f}"),
    ("error_deg", "error against the truth e_x, e_y, e_z [deg]", "{:+.2e}"),
)


def fmt(value, spec: str) -> str:
    """Jinja filter form of :func:`~dgeo_graph.report.text.num` (``values | map('fmt', '{:.5f}')``)."""
    return num(value, spec)


def corr_colour(value) -> str:
    """A background for a correlation coefficient: white at 0, deeper blue/red towards ±1."""
    if value is None or not math.isfinite(value):
        return "transparent"
    a = min(abs(float(value)), 1.0) * 0.55
    return f"rgba(43, 87, 151, {a:.2f})" if value >= 0 else f"rgba(179, 38, 30, {a:.2f})"


def software_versions() -> dict:
    """The report's own software (shown in the footer)."""
    import jinja2
    import matplotlib

    from dgeo_graph import __version__

    return {"dgeo_graph": __version__, "matplotlib": matplotlib.__version__, "jinja2": jinja2.__version__}


def environment():
    """The Jinja2 environment: templates of this package, autoescape on for every template."""
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("dgeo_graph.report", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["fmt"] = fmt
    env.globals.update(num=num, corr_colour=corr_colour, components=COMPONENTS, asprs_rows=asprs_rows, asprs_min=ASPRS_MIN_CHECK_POINTS)
    env.globals.update(gnss_header=table_header, gnss_rows=table_rows, latency_text=latency_text)
    return env


def render(report, plots=(), links: dict | None = None) -> str:
    """The page of ``report`` with ``plots`` (:class:`~dgeo_graph.report.plot.Plot`);
    ``links``: {project: relative link} of a batch's per-project reports."""
    template = environment().get_template("report.html.j2")
    angles = ", ".join(report.angle_names)
    stat_rows = tuple((key, label.format(angles=angles), f) for key, label, f in STAT_ROWS)
    return template.render(
        report=report, plots=plots, worst=worst_photos(report.residuals), software=software_versions(), links=links or {}, stat_rows=stat_rows
    )
