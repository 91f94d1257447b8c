"""The calibration problem of a project's settings (what ``dgeo calibrate``, ``dgeo compare``
and ``dgeo demo`` solve): the INS and photo records read, matched and expressed in the
object frame; the nonlinear estimator's options; a simulated project's truth file.

Messages name settings, never flags.
"""

from __future__ import annotations

import dataclasses

from dgeo_graph.errors import InputError
from dgeo_graph.project import checks, inputs
from dgeo_graph.project.settings import Settings

__all__ = ["problem_from_settings", "read_photo_of", "nonlinear_options", "with_overridden_sigmas"]


def problem_from_settings(settings: Settings):
    """The CalibrationProblem of ``settings``: INS (file or trajectory + events) and photo
    records read, matched and expressed in the object frame."""
    from dgeo_graph.estimate.problem import make_problem

    inputs.require(settings, *inputs.ins_keys(settings), "photo", "crs", "system")
    conv = inputs.convention(settings)
    ins = inputs.read_ins(settings)
    photo_unit = inputs.photo_angle_unit(settings, conv)
    photo = read_photo_of(settings, ins, conv, photo_unit)
    problem = checks.with_travel_warning(
        make_problem(ins, photo, conv, *inputs.frame_and_origin(settings, conv), mounting_deg=settings.mounting, require_all_ins=settings.require_all_ins), ins
    )
    ins_unit = settings.ins_angle_unit
    if settings.trajectory is not None and inputs.trajectory_kind(settings) == "sbet":
        ins_unit = "rad"  # an SBET's angles, whatever the INS-file default says
    problem.settings.update({"ins_angle_unit": ins_unit, "photo_angle_unit": photo_unit})
    return problem


def with_overridden_sigmas(settings: Settings, problem):
    """``problem`` with a warning for each sigma setting of the angle calibration that
    overrides per-photo sigma columns of its file ('ins_sigma', 'photo_sigma': the setting
    wins there, :class:`~dgeo_graph.estimate.options.NonlinearOptions`; the columns are not
    used)."""
    found = []
    for key, unit, records, what in (
        ("ins_sigma", settings.ins_sigma_unit, problem.ins, "attitude"),
        ("photo_sigma", settings.photo_sigma_unit, problem.photo, "photo angle"),
    ):
        value = getattr(settings, key)
        if value is not None and (getattr(records, "sigma", None) is not None or getattr(records, "cov", None) is not None):
            values = ", ".join(f"{v:g}" for v in value)
            found.append(f"setting {key!r} ({values} {unit}) overrides the per-photo {what} sigmas of {records.source} (they are not used)")
    return dataclasses.replace(problem, warnings=(*problem.warnings, *found)) if found else problem


def read_photo_of(settings: Settings, ins, conv, photo_unit: str):
    """The photo records of setting 'photo': a CSV of the system's angles (in ``photo_unit``),
    or another tool's exterior-orientation file (:mod:`dgeo_graph.io.formats`), whose attitudes
    become the system's angles in the object frame the calibration runs in (setting 'frame'
    and its origin, as :func:`~dgeo_graph.estimate.problem.make_problem` makes it), through
    each photo's nav frame (:func:`dgeo_graph.io.oriented.angles_in`)."""
    from dgeo_graph.io.files import read_photo_csv
    from dgeo_graph.io.formats import detect

    fmt = detect("photo", settings.photo, settings.photo_format)
    if fmt == "csv":
        return read_photo_csv(settings.photo, photo_unit, conv.angle_names)
    from dgeo_graph.estimate.problem import problem_frame
    from dgeo_graph.io.oriented import angles_in
    from dgeo_graph.io.readers import read_oriented
    from dgeo_graph.records import PhotoRecords

    unit = settings.photo_angle_unit if "photo_angle_unit" in settings.given else None
    photos = read_oriented(settings.photo, fmt, ins.position_crs, unit)
    frame, origin = inputs.frame_and_origin(settings, conv)
    angles = angles_in(photos, conv, problem_frame(ins, photos.ids, conv, frame, origin))
    return PhotoRecords(ids=photos.ids, phi=angles[:, 0], omega=angles[:, 1], kappa=angles[:, 2], source=photos.source)


def nonlinear_options(settings: Settings):
    """NonlinearOptions from the settings (sigmas converted to radians here, at the edge)."""
    from dgeo_graph.estimate.options import NonlinearOptions
    from dgeo_graph.units import to_rad

    for key, unit in (("ins_sigma", settings.ins_sigma_unit), ("photo_sigma", settings.photo_sigma_unit)):
        value = getattr(settings, key)
        if value is not None and not all(v > 0 for v in value):
            raise InputError(
                f"setting {key!r} ({key!r} in a project file): standard deviations must be > 0, got {','.join(f'{v:g}' for v in value)} {unit}", key=key
            )
    for key in ("robust_threshold", "blunder_threshold"):
        value = getattr(settings, key)
        if value is not None and not value > 0:
            raise InputError(f"setting {key!r} ({key!r} in a project file): must be > 0, got {value:g}", key=key)
    kwargs = {}
    for key, unit in (("ins_sigma", settings.ins_sigma_unit), ("photo_sigma", settings.photo_sigma_unit)):
        if getattr(settings, key) is not None:
            kwargs[key] = tuple(float(v) for v in to_rad(getattr(settings, key), unit))
    for key in ("robust", "robust_threshold", "blunder_threshold", "snooping_level"):
        if getattr(settings, key) is not None:
            kwargs[key] = getattr(settings, key)
    if settings.exclude_blunders:
        kwargs["exclude_blunders"] = True
    try:
        return NonlinearOptions(**kwargs)
    except ValueError as exc:  # e.g. a sigma of 5e-324 deg is 0 rad: not a usable standard deviation
        raise InputError(f"nonlinear settings: {exc}") from None
