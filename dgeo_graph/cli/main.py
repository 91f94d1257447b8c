"""The ``dgeo`` command: a thin adapter over the library.

Each subcommand parses its flags (or a PROJECT.toml, with flags overriding it), calls
library functions, and writes or prints. A user's mistake becomes one line on stderr
(``dgeo: error: ...``) and exit status 1; nothing is written then.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

from dgeo_graph.cli import commands_io
from dgeo_graph import conventions
from dgeo_graph.estimate.problem import calibrate_linear, make_problem
from dgeo_graph.georef.eo import exterior_orientation
from dgeo_graph.geometry.frames import OBJECT_FRAMES
from dgeo_graph.errors import GeodesyError
from dgeo_graph.errors import InputError
from dgeo_graph.io.files import read_ins_csv, read_photo_csv, write_eo_csv
from dgeo_graph.io.tables import check_output_file
from dgeo_graph.project.settings import Settings, load_project, parse_triple, resolve
from dgeo_graph.errors import DataError
from dgeo_graph.estimate.result import write_json_atomic
from dgeo_graph.errors import SingularAttitudeError
from dgeo_graph.units import ANGLE_UNITS, from_rad, to_rad

USER_ERRORS = (InputError, DataError, GeodesyError, SingularAttitudeError, np.linalg.LinAlgError)

#: beyond these a calibration is almost surely a convention, frame or unit mix-up (the
#: paper's system reached 0.003/0.011 gon; boresights are mounted to within a few degrees)
IMPLAUSIBLE_RESIDUAL_GON = 0.5
IMPLAUSIBLE_MISALIGNMENT_DEG = 10.0


class _Parser(argparse.ArgumentParser):
    """argparse with the project's error form: one line on stderr, then exit status 2."""

    def error(self, message):
        self.exit(2, f"dgeo: error: {self.prog}: {message} (see {self.prog} --help)\n")


# --------------------------------------------------------------------------------------
# shared flags
# --------------------------------------------------------------------------------------


def _add_common(p: argparse.ArgumentParser, *, positional: str):
    p.add_argument(positional, nargs="?", help="PROJECT.toml (settings; flags override them)" if positional == "project" else "INS.csv or PROJECT.toml")
    p.add_argument("--crs", help="CRS of the positions, e.g. EPSG:31466 (projected), EPSG:4979 (lat/lon), EPSG:4978 (ECEF)")
    p.add_argument("--system", help=f"photogrammetric angle convention: {', '.join(conventions.all_names())}")
    p.add_argument("--frame", choices=OBJECT_FRAMES, help="object frame (default tangent; yaw/pitch/roll systems: local-level, their only one)")
    p.add_argument("--origin", metavar="E,N,H", help="tangent-plane origin in the position columns (default: block centre)")
    p.add_argument("--ins-angle-unit", choices=ANGLE_UNITS, help="unit of roll, pitch, heading (default deg)")
    p.add_argument("--photo-angle-unit", choices=ANGLE_UNITS, help="unit of phi, omega, kappa (default gon)")
    p.add_argument("-o", "--output", help="output file")


def _add_nonlinear(p: argparse.ArgumentParser):
    g = p.add_argument_group("nonlinear estimator")
    g.add_argument("--ins-sigma", metavar="R,P,H", help="INS roll, pitch, heading standard deviations (default 0.005,0.005,0.025 deg)")
    g.add_argument("--ins-sigma-unit", choices=ANGLE_UNITS, help="unit of --ins-sigma (default deg)")
    g.add_argument("--photo-sigma", metavar="A,B,C", help="photogrammetric standard deviations in the --system's angle order (phi,omega,kappa; yaw,pitch,roll for ypr and dji-gimbal) (default: the paper's 0.003 gon, 0.011 gon on the turn about the view axis: kappa, ypr's yaw, dji's roll)")
    g.add_argument("--photo-sigma-unit", choices=ANGLE_UNITS, help="unit of --photo-sigma (default gon)")
    g.add_argument("--robust", choices=("huber", "cauchy"), help="robust kernel")
    g.add_argument("--robust-threshold", type=float, metavar="K", help="robust kernel threshold (normalised residual)")
    g.add_argument("--exclude-blunders", action="store_true", default=None, help="re-adjust without the photos data snooping flags")
    g.add_argument("--blunder-threshold", type=float, metavar="W", help="critical normalised residual for the blunder report")


def _flags(args: argparse.Namespace, keys) -> dict:
    out = {}
    for key in keys:
        value = getattr(args, key, None)
        if value is None:
            continue
        if key in ("origin", "misalignment", "ins_sigma", "photo_sigma"):
            value = parse_triple(value, "--" + key.replace("_", "-"))
        out[key] = value
    return out


_COMMON_KEYS = ("crs", "system", "frame", "origin", "ins_angle_unit", "photo_angle_unit", "output")
_NONLINEAR_KEYS = ("ins_sigma", "ins_sigma_unit", "photo_sigma", "photo_sigma_unit", "robust", "robust_threshold", "exclude_blunders", "blunder_threshold")


def _settings(args, keys, positional_key: str | None):
    """(Settings, project file path or None): the project's values overlaid by the flags."""
    project, project_path = {}, None
    flags = _flags(args, keys)
    given = getattr(args, positional_key, None) if positional_key else None
    if given is not None:
        if given.lower().endswith(".toml"):
            project = load_project(given)
            project_path = os.path.abspath(given)
        elif positional_key == "ins_or_project":
            flags["ins"] = given
        else:
            raise InputError(f"{given}: expected a PROJECT.toml file")
    return resolve(project, flags), project_path


def _inputs_of(settings: Settings, project_path: str | None) -> list:
    paths = [settings.ins, settings.photo, settings.calibration, settings.trajectory, settings.events, settings.truth, project_path]
    return [p for p in paths if p]


def _check_output(settings: Settings, project_path: str | None, required: bool = True, empty_folder_ok: bool = False) -> str | None:
    out = settings.output
    if out is None:
        if required:
            raise InputError("no output file: give -o/--output (or 'output' in the project file)")
        return None
    if not str(out).strip():
        raise InputError("-o/--output is empty; expected an output file path")
    if os.path.exists(out) and not os.path.isdir(out):
        check_output_file(out)  # not /dev/null or a pipe: the rename would replace it
    real_out = os.path.realpath(out)
    for p in _inputs_of(settings, project_path):
        if os.path.realpath(p) == real_out or (os.path.exists(p) and os.path.exists(out) and os.path.samefile(p, out)):
            raise InputError(f"{out}: the output file is also an input; choose another output path")
    if os.path.isdir(out) and not (empty_folder_ok and not os.listdir(out)):
        raise InputError(f"{out}: is a folder; expected an output file path" + (" (or a new or empty folder)" if empty_folder_ok else ""))
    return out


def _require(settings: Settings, *keys):
    for key in keys:
        if getattr(settings, key) is None:
            flag = "--" + key.replace("_", "-")
            raise InputError(f"missing setting {key!r}: give {flag} (or {key!r} in the project file)")
    if settings.system is not None:
        _convention(settings)


def _convention(settings: Settings):
    """The convention of --system: the registry's names and aliases (pix4d-opk ...) and the
    yaw/pitch/roll ones (ypr, dji-gimbal)."""
    try:
        return conventions.get_any(settings.system)
    except (KeyError, ValueError):
        raise InputError(
            f"--system: unknown photogrammetric system {settings.system!r}; expected one of "
            f"{', '.join(conventions.all_names())} (or an alias such as pix4d-opk)"
        ) from None


def _frame_and_origin(settings: Settings, convention) -> tuple:
    """(frame, origin) for ``convention``: --frame/--origin as given, except that a
    convention which fixes its frame (yaw/pitch/roll: local-level, no origin) takes it when
    --frame was not given, and a --system flag sets aside the frame and origin a project
    file holds for its own system (flags win). A --frame or --origin flag that contradicts
    the convention is refused (calibration.check_frame)."""
    frame, origin = settings.frame, settings.origin
    system_flag = "system" in settings.flags
    if convention.object_frame is not None:
        if "frame" not in settings.given or (system_flag and "frame" not in settings.flags):
            frame = convention.object_frame
        if system_flag and "origin" not in settings.flags:
            origin = None
    elif frame == "local-level" and system_flag and "frame" not in settings.flags:
        frame = "tangent"  # a yaw/pitch/roll project's frame, set aside by --system
    return frame, origin


def _read_ins(settings: Settings):
    commands_io.check_ins_source(settings)
    if settings.trajectory is not None or settings.events is not None:
        return commands_io.ins_from_settings(settings)
    return read_ins_csv(settings.ins, settings.crs, settings.ins_angle_unit)


def _problem(settings: Settings):
    _require(settings, *commands_io.ins_keys(settings), "photo", "crs", "system")
    conv = _convention(settings)
    ins = _read_ins(settings)
    photo = read_photo_csv(settings.photo, settings.photo_angle_unit, conv.angle_names)
    problem = make_problem(ins, photo, conv, *_frame_and_origin(settings, conv))
    ins_unit = settings.ins_angle_unit
    if settings.trajectory is not None and commands_io.trajectory_format(settings.trajectory, settings.format) == "sbet":
        ins_unit = "rad"  # an SBET's angles, whatever the INS-file default says
    problem.settings.update({"ins_angle_unit": ins_unit, "photo_angle_unit": settings.photo_angle_unit})
    return problem


def nonlinear_options(settings: Settings):
    """NonlinearOptions from the settings (sigmas converted to radians here, at the edge)."""
    from dgeo_graph.estimate.angle_graph import NonlinearOptions

    for key, unit in (("ins_sigma", settings.ins_sigma_unit), ("photo_sigma", settings.photo_sigma_unit)):
        value = getattr(settings, key)
        if value is not None and not all(v > 0 for v in value):
            raise InputError(
                f"--{key.replace('_', '-')} ({key!r} in a project file): standard deviations must be > 0, "
                f"got {','.join(f'{v:g}' for v in value)} {unit}"
            )
    for key in ("robust_threshold", "blunder_threshold"):
        value = getattr(settings, key)
        if value is not None and not value > 0:
            raise InputError(f"--{key.replace('_', '-')} ({key!r} in a project file): must be > 0, got {value:g}")
    kwargs = {}
    if settings.ins_sigma is not None:
        kwargs["ins_sigma"] = tuple(float(v) for v in to_rad(settings.ins_sigma, settings.ins_sigma_unit))
    if settings.photo_sigma is not None:
        kwargs["photo_sigma"] = tuple(float(v) for v in to_rad(settings.photo_sigma, settings.photo_sigma_unit))
    if settings.robust is not None:
        kwargs["robust"] = settings.robust
    if settings.robust_threshold is not None:
        kwargs["robust_threshold"] = settings.robust_threshold
    if settings.exclude_blunders:
        kwargs["exclude_blunders"] = True
    if settings.blunder_threshold is not None:
        kwargs["blunder_threshold"] = settings.blunder_threshold
    try:
        return NonlinearOptions(**kwargs)
    except ValueError as exc:  # e.g. a sigma of 5e-324 deg is 0 rad: not a usable standard deviation
        raise InputError(f"nonlinear settings: {exc}") from None


def _calibrate(settings: Settings, problem):
    if settings.method == "linear":
        return calibrate_linear(problem)
    from dgeo_graph.estimate.angle_graph import calibrate_nonlinear

    return calibrate_nonlinear(problem, nonlinear_options(settings))


def summary(result, problem) -> str:
    """A short, readable summary of a calibration result."""
    e = from_rad(result.misalignment, "deg")
    s = from_rad(result.misalignment_std, "deg")
    r = from_rad(result.residual_std, "gon")
    lines = [
        f"{len(result.photo_ids)} photos, {problem.convention.name.upper()}, {problem.settings['frame']} frame, {problem.settings['crs']}",
        f"method {result.method} (misalignment model {result.misalignment_model})",
        "misalignment [deg]  " + "  ".join(f"e_{a} = {v:+.4f} +- {sd:.4f}" for a, v, sd in zip("xyz", e, s)),
        "residual std [gon]  " + "  ".join(f"{a} {v:.4f}" for a, v in zip(problem.convention.angle_names, r)) + f"   s0 = {result.s0:.3g}" + (" (matrix-element units, unweighted)" if result.method == "linear" else " (unit weight)"),
    ]
    sig = result.extra.get("sigmas")
    if sig:
        def triple(value):
            return "/".join(f"{v:g}" for v in value) if isinstance(value, list) else "per photo"

        ins, photo = triple(sig.get("ins_sigma_deg")), triple(sig.get("photo_sigma_gon"))
        lines.append(
            f"sigmas used        INS {ins} deg (roll/pitch/heading), {sig['ins_sigma_source']}; "
            f"photo {photo} gon ({'/'.join(problem.convention.angle_names)}), {sig['photo_sigma_source']}"
        )
    if result.iterations is not None:
        lines.append(f"iterations {result.iterations}, converged {result.converged}")
    if result.blunders:
        lines.append(f"blunders: {', '.join(result.blunders)}")
    worst = float(np.nanmax(r)) if np.any(np.isfinite(r)) else float("nan")
    size = float(np.degrees(np.linalg.norm(result.misalignment)))
    if worst > IMPLAUSIBLE_RESIDUAL_GON or size > IMPLAUSIBLE_MISALIGNMENT_DEG:
        lines.append(
            f"warning: residual std up to {worst:.3g} gon and |e| = {size:.3g} deg are far beyond any INS/bundle "
            f"accuracy or mounting tolerance: check --system, --frame and the angle units (`dgeo detect` tries them all)"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# subcommands
# --------------------------------------------------------------------------------------


def cmd_calibrate(args) -> int:
    settings, project_path = _settings(args, ("ins", "photo", "method", *_COMMON_KEYS, *_NONLINEAR_KEYS, *commands_io.IO_KEYS), "project")
    if settings.method == "linear":
        # a project file may hold sigmas for compare; a flag given for this run would be ignored
        for key in _flags(args, _NONLINEAR_KEYS):
            raise InputError(f"--{key.replace('_', '-')} applies only to --method nonlinear (the linear adjustment is unweighted)")
    out = _check_output(settings, project_path)
    problem = _problem(settings)
    result = _calibrate(settings, problem)
    write_json_atomic(out, result.to_json())
    print(summary(result, problem))
    print(f"written {out}")
    return 0


def _misalignment_of(settings: Settings):
    """(e [rad] or None, model) from --misalignment or --calibration RESULT.json."""
    if settings.misalignment is not None and settings.calibration is not None:
        raise InputError("give either --misalignment or --calibration, not both")
    if settings.calibration is not None:
        for key in ("misalignment_model", "misalignment_unit"):
            if key in settings.given:
                raise InputError(
                    f"--{key.replace('_', '-')} ({key!r} in a project file) conflicts with --calibration: "
                    f"{settings.calibration} carries the misalignment, its unit and its model"
                )
    if settings.misalignment is not None:
        return _plausible_misalignment(to_rad(settings.misalignment, settings.misalignment_unit), "--misalignment"), settings.misalignment_model
    if settings.calibration is None:
        return None, settings.misalignment_model
    path = settings.calibration
    try:
        with open(path) as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such calibration file") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not a JSON calibration result ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with 'misalignment_deg' and 'misalignment_model'")
    for key in ("misalignment_deg", "misalignment_model"):
        if key not in data:
            raise InputError(f"{path}: missing key {key!r} (expected a RESULT.json written by dgeo calibrate)")
    def triple(key):
        value = data[key]
        # JSON (as Python reads it) admits NaN and Infinity: a misalignment must be finite
        if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            raise InputError(f"{path}: key {key!r} must be a list of 3 finite numbers, got {json.dumps(value)[:80]}")
        return np.asarray(value, dtype=float)

    e = triple("misalignment_deg")
    model = data["misalignment_model"]
    if model not in ("exact", "first-order"):
        raise InputError(f"{path}: key 'misalignment_model' is {model!r}; expected exact or first-order")
    if "misalignment_rad" in data:  # full precision; it must agree with the degrees
        e_rad = triple("misalignment_rad")
        if np.max(np.abs(e_rad - to_rad(e, "deg"))) > 1e-9:
            raise InputError(f"{path}: keys 'misalignment_rad' and 'misalignment_deg' disagree; expected the same misalignment")
        return _plausible_misalignment(e_rad, path), model
    return _plausible_misalignment(to_rad(e, "deg"), path), model


def _plausible_misalignment(e, where: str):
    """A misalignment is a rotation vector of at most half a turn (|e| <= 180 deg; a
    boresight is a mounting error of a few degrees): beyond, the numbers are a mistake."""
    e = np.asarray(e, dtype=float)
    biggest = float(np.max(np.abs(e)))  # before the norm, which would overflow on 1e300
    size = float(np.degrees(np.linalg.norm(e))) if biggest <= np.pi else math.degrees(biggest)
    if not size <= 180.0:
        raise InputError(f"{where}: the misalignment has |e| = {size:.6g} deg; expected a rotation of at most 180 deg (a boresight is a few degrees)")
    return e


def cmd_convert(args) -> int:
    keys = ("misalignment", "misalignment_unit", "misalignment_model", "calibration", *_COMMON_KEYS, *commands_io.IO_KEYS, "to")
    settings, project_path = _settings(args, keys, "ins_or_project")
    out = _check_output(settings, project_path, empty_folder_ok=(settings.to or "").lower() == "colmap")
    commands_io.check_export_flags(settings, args)
    _require(settings, *commands_io.ins_keys(settings), "crs", "system")
    e, model = _misalignment_of(settings)
    ins = _read_ins(settings)
    conv = _convention(settings)
    frame, origin = _frame_and_origin(settings, conv)
    eo = exterior_orientation(ins, conv, frame, origin, e, model)
    if settings.to is not None:
        print(commands_io.write_tool_export(settings, args, out, eo))
        return 0
    write_eo_csv(out, eo, settings.photo_angle_unit)
    print(f"{len(eo.ids)} photos converted to {eo.convention.name.upper()} ({eo.frame_name} frame, {settings.photo_angle_unit}); written {out}")
    return 0


def cmd_compare(args) -> int:
    from dgeo_graph.estimate.compare import compare, format_table

    settings, project_path = _settings(args, ("ins", "photo", "truth", *_COMMON_KEYS, *_NONLINEAR_KEYS), "project")
    out = _check_output(settings, project_path, required=False)
    problem = _problem(settings)
    truth = None
    if settings.truth is not None:
        try:
            with open(settings.truth) as fh:
                truth = json.load(fh)
        except FileNotFoundError:
            raise InputError(f"{settings.truth}: no such truth file") from None
        except json.JSONDecodeError as exc:
            raise InputError(f"{settings.truth}: not JSON ({exc.msg} at line {exc.lineno})") from None
        _check_truth(settings.truth, truth)
    report = compare(problem, nonlinear_options(settings), truth)
    if out is not None:
        write_json_atomic(out, report)
    print(format_table(report))
    if out is not None:
        print(f"written {out}")
    return 0


def _check_truth(path: str, truth) -> None:
    keys = ("misalignment_deg", "misalignment_gon", "misalignment_rad")
    if not isinstance(truth, dict) or not any(k in truth for k in keys):
        raise InputError(f"{path}: expected a JSON object with one of {', '.join(keys)}")
    key = next(k for k in keys if k in truth)
    value = truth[key]
    if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise InputError(f"{path}: key {key!r} must be a list of 3 finite numbers")


def demo_project_path() -> str:
    from dgeo_graph.datasets import DATA_DIR

    return str(DATA_DIR / "lab_demo" / "project.toml")


def cmd_demo(args) -> int:
    path = demo_project_path()
    project = load_project(path)
    settings = resolve(project, {})
    problem = _problem(settings)
    with open(settings.truth) as fh:
        truth = json.load(fh)
    print(f"dgeo demo: the shipped lab calibration ({path})")
    true_e = np.asarray(truth["misalignment_deg"])
    print("true misalignment [deg]  " + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", true_e)))
    from dgeo_graph.estimate.angle_graph import calibrate_nonlinear

    results = [calibrate_linear(problem), calibrate_nonlinear(problem, nonlinear_options(settings))]
    for result in results:
        print()
        print(summary(result, problem))
        err = from_rad(result.misalignment, "deg") - true_e
        print("error [deg]          " + "  ".join(f"e_{a} = {v:+.4f}" for a, v in zip("xyz", err)))
    return 0


# --------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="dgeo",
        description="Direct georeferencing from GNSS/INS and INS-camera misalignment calibration (Baeumker & Heimes 2001).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("convert", help="INS roll/pitch/heading -> phi/omega/kappa of a bundle system")
    _add_common(p, positional="ins_or_project")
    p.add_argument("--misalignment", metavar="EX,EY,EZ", help="misalignment to apply (paper eq. 2 sign)")
    p.add_argument("--misalignment-unit", choices=ANGLE_UNITS, help="unit of --misalignment (default deg)")
    p.add_argument("--misalignment-model", choices=("exact", "first-order"), help="exact rotation exp(-[e]x) (default) or the paper's first-order matrix (1)")
    p.add_argument("--calibration", metavar="RESULT.json", help="take the misalignment and its model from a calibration result")
    commands_io.add_trajectory_flags(p)
    commands_io.add_export_flags(p)
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("calibrate", help="estimate the INS-camera misalignment")
    _add_common(p, positional="project")
    p.add_argument("--ins", help="INS file (CSV)")
    p.add_argument("--photo", help="photogrammetric angles (CSV)")
    p.add_argument("--method", choices=("linear", "nonlinear"), help="linear: the paper's closed form; nonlinear: the factor graph")
    _add_nonlinear(p)
    commands_io.add_trajectory_flags(p)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("compare", help="linear and nonlinear calibration side by side")
    _add_common(p, positional="project")
    p.add_argument("--ins", help="INS file (CSV)")
    p.add_argument("--photo", help="photogrammetric angles (CSV)")
    p.add_argument("--truth", help="truth.json of a simulated project (adds each estimate's error)")
    _add_nonlinear(p)
    p.set_defaults(func=cmd_compare)

    commands_io.add_interpolate_parser(sub)
    commands_io.add_detect_parser(sub)

    p = sub.add_parser("demo", help="calibrate the shipped lab project and print a summary")
    p.set_defaults(func=cmd_demo)
    return parser


def flag_of(key: str) -> str:
    """The command-line flag of a setting key (``ins_sigma`` -> ``--ins-sigma``)."""
    return "--" + key.replace("_", "-")


def render_error(exc: BaseException) -> str:
    """One line for a user's error. An error about a setting (``exc.key``) whose message
    starts with ``"<key>: "`` is shown under the setting's flag and its project-file key:
    ``--origin ('origin' in a project file): ...``; the library never names flags."""
    message = " ".join(str(exc).split())
    key = getattr(exc, "key", None)
    if key and message.startswith(f"{key}: "):
        message = f"{flag_of(key)} ({key!r} in a project file): {message[len(key) + 2:]}"
    return message


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.func(args)
        sys.stdout.flush()  # a closed pipe (dgeo demo | head) shows here, not at exit
        return rc
    except USER_ERRORS as exc:
        print(f"dgeo: error: {render_error(exc)}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # the reader went away: no traceback; stdout to devnull so the exit flush is quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except OSError as exc:  # a file the system refused (name too long, permission, disk full)
        name = exc.filename2 or exc.filename  # a rename's target, else the file
        where = f"{name}: " if name else ""
        print(f"dgeo: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
