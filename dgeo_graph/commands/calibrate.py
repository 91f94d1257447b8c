"""``dgeo calibrate``: the INS-camera misalignment of a project (linear or nonlinear), and
its RESULT.json.

Example (no argparse)::

    from dgeo_graph.commands import calibrate
    from dgeo_graph.project.toml import settings_for
    settings = settings_for("datasets/paper/project.toml", "calibrate", method="nonlinear", output="R.json")
    run = calibrate.run(settings)
    print(run.result.misalignment, run.summary)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dgeo_graph.errors import InputError
from dgeo_graph.project import checks, inputs
from dgeo_graph.project.problem import nonlinear_options, problem_from_settings, with_overridden_sigmas
from dgeo_graph.project.settings import NONLINEAR_KEYS, Settings

__all__ = ["CalibrationRun", "run", "calibration_payload", "input_roles", "summary"]


@dataclass(frozen=True)
class CalibrationRun:
    """One calibration: its problem, result, the file written (or None), a summary and the
    warnings (``result.warnings``: in RESULT.json too; the command prints them on stderr)."""

    settings: Settings
    problem: object
    result: object
    output: str | None
    summary: str
    warnings: tuple = field(default=())


def _estimate(settings: Settings, problem, callback=None):
    from dgeo_graph.estimate.problem import calibrate_linear

    if settings.method == "linear":
        return calibrate_linear(problem)
    from dgeo_graph.estimate.angle_graph import calibrate_nonlinear

    return calibrate_nonlinear(problem, nonlinear_options(settings), callback)


def run(settings: Settings, callback=None) -> CalibrationRun:
    """Calibrate the misalignment as ``settings`` say; RESULT.json written to ``settings.output``
    (checked before any work) when it is set. ``callback(iteration, cost)`` after each
    accepted step of the nonlinear adjustment (a progress display)."""
    from dgeo_graph.io.results import write_json_atomic

    if settings.method == "linear":
        # a project file may hold sigmas for compare; a setting given for this run would be ignored
        for key in NONLINEAR_KEYS:
            if key in settings.flags:
                raise InputError(f"setting {key!r} applies only to setting 'method' = nonlinear (the linear adjustment is unweighted)", key=key)
    out = inputs.check_output(settings, required=False)
    from dgeo_graph.estimate.result import with_warnings

    problem = problem_from_settings(settings)
    if settings.method != "linear":
        problem = with_overridden_sigmas(settings, problem)
    result = with_warnings(_estimate(settings, problem, callback), problem)
    if out is not None:
        write_json_atomic(out, calibration_payload(settings, problem, result))
    return CalibrationRun(settings, problem, result, out, summary(result, problem), result.warnings)


def calibration_payload(settings: Settings, problem, result) -> dict:
    """RESULT.json: the result's keys, the inputs (paths, SHA-256, sizes), the software
    versions, and per photo its INS time and object-frame position (for reports)."""
    from dgeo_graph.io.provenance import input_files_json, photo_context_json, software_json, with_context
    from dgeo_graph.io.results import calibration_json

    payload = with_context(calibration_json(result), photo_context_json(problem, result.photo_ids))
    payload.update(checks.matching_json(problem))
    payload["inputs"] = input_files_json(input_roles(settings))
    payload["software"] = software_json()
    return payload


def input_roles(settings: Settings) -> list:
    """(role, path, format) of every input file of ``settings``."""
    keys = ("ins", "photo", "calibration", "trajectory", "events", "truth", "observations", "points")
    return inputs.input_files(settings, keys) + [("project", settings.project, "toml")]


def summary(result, problem) -> str:
    """A short, readable summary of a calibration result (stdout; its warnings are not in it:
    ``result.warnings`` go to stderr and the result JSON)."""
    from dgeo_graph.io.results import sigmas_json
    from dgeo_graph.units import from_rad

    e = from_rad(result.misalignment, "deg")
    s = from_rad(result.misalignment_std, "deg")
    r = from_rad(result.residual_std, "gon")
    names = problem.convention.angle_names
    lines = [
        f"{len(result.photo_ids)} photos, {problem.convention.name.upper()}, {problem.settings['frame']} frame, {problem.settings['crs']}",
        *filter(None, [checks.matching_line(problem)]),
        f"method {result.method} (misalignment model {result.misalignment_model})",
        "misalignment [deg]  " + "  ".join(f"e_{a} = {v:+.4f} +- {sd:.4f}" for a, v, sd in zip("xyz", e, s)),
        "residual std [gon]  "
        + "  ".join(f"{a} {v:.4f}" for a, v in zip(names, r))
        + f"   s0 = {result.s0:.3g}"
        + (" (matrix-element units, unweighted)" if result.method == "linear" else " (unit weight)"),
    ]
    sig = sigmas_json(result.diagnostics.stochastic) if getattr(result, "diagnostics", None) is not None else None
    if sig:

        def triple(value):
            return "/".join(f"{v:g}" for v in value) if isinstance(value, list) else "per photo"

        lines.append(
            f"sigmas used        INS {triple(sig.get('ins_sigma_deg'))} deg (roll/pitch/heading), {sig['ins_sigma_source']}; "
            f"photo {triple(sig.get('photo_sigma_gon'))} gon ({'/'.join(names)}), {sig['photo_sigma_source']}"
        )
    if result.iterations is not None:
        lines.append(f"iterations {result.iterations}, converged {result.converged}")
    level = getattr(getattr(result, "diagnostics", None), "snooping_level", None)
    if level is not None:
        lines.append(
            f"data snooping       {level.level} level, |w| > {level.critical:.3g} on {level.tests} tests: "
            f"{level.expected_false_alarms:.2g} false alarm(s) expected, {len(result.blunders)} photo(s) flagged"
        )
    if result.blunders:
        lines.append(f"blunders: {', '.join(result.blunders)}")
    # warnings are not part of the summary: they go to stderr and RESULT.json (result.warnings)
    return "\n".join(lines)
