"""Reports a person reads: one self-contained HTML page (plots embedded, no network) or
Markdown text, from the result files the commands write (RESULT.json, COMPARE.json,
BUNDLE.json, GEOREF.json) or a batch folder (summary.csv and each project's result).

The report reads those files only and never re-runs an adjustment. Layers: :mod:`.data`,
:mod:`.calibration`, :mod:`.bundle`, :mod:`.batch` read the files into a typed
:class:`~dgeo_graph.report.data.Report`; :mod:`.figures` draws its plots (matplotlib, Agg);
:mod:`.html` (Jinja2, autoescaped) and :mod:`.markdown` write it; :mod:`.build` ties them
together. matplotlib and Jinja2 are the optional extra ``report``.

Example::

    from dgeo_graph import report
    report.build("RESULT.json", "report.html")
"""

from dgeo_graph.report.build import ReportRun, build, check_output, report_of

__all__ = ["ReportRun", "build", "check_output", "report_of"]
