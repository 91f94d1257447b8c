"""``dgeo compare``: the linear and the nonlinear calibration of a project side by side (with
the truth of a simulated project), and its COMPARE.json."""

from __future__ import annotations

from dataclasses import dataclass, field

from dgeo_graph.io.result_files import read_truth_json
from dgeo_graph.project import checks, inputs
from dgeo_graph.project.problem import nonlinear_options, problem_from_settings, with_overridden_sigmas
from dgeo_graph.project.settings import Settings

__all__ = ["ComparisonRun", "run"]


@dataclass(frozen=True)
class ComparisonRun:
    """One comparison of the linear and nonlinear methods (``report``: COMPARE.json's dict,
    its ``warnings`` those of the run)."""

    settings: Settings
    problem: object
    report: dict
    output: str | None
    table: str
    warnings: tuple = field(default=())


def run(settings: Settings, callback=None) -> ComparisonRun:
    """The linear and the nonlinear calibration side by side (with the truth of a simulated
    project when ``settings.truth`` is set); COMPARE.json written when ``settings.output`` is.
    ``callback(iteration, cost)`` after each accepted step of the nonlinear adjustment."""
    from dgeo_graph.estimate.compare import compare as compare_methods
    from dgeo_graph.io.results import comparison_json, comparison_table, write_json_atomic

    out = inputs.check_output(settings, required=False)
    problem = with_overridden_sigmas(settings, problem_from_settings(settings))
    truth = read_truth_json(settings.truth) if settings.truth is not None else None
    comparison = compare_methods(problem, nonlinear_options(settings), truth, callback)
    report = comparison_json(comparison) | checks.matching_json(problem)
    if out is not None:
        write_json_atomic(out, report)
    table = "\n".join(filter(None, [checks.matching_line(problem), comparison_table(report)]))
    return ComparisonRun(settings, problem, report, out, table, comparison.warnings)
