"""Settings: every setting of the commands, typed, and how a project file's values and the
command line's combine (the command line wins).

A project file (:mod:`dgeo_graph.project.toml`) holds the same settings as the command-line
flags, under the flags' names with ``_`` for ``-`` (``ins_angle_unit = "deg"``). Paths are
relative to the project file's folder. An unknown key, a wrong type or a value outside its
choices is an error naming the key. Each command reads the keys it takes
(:data:`COMMAND_KEYS`); its output is given in its own table (``[calibrate] output = ...``)
so that running a project's commands in turn never replaces one's result with another's.
Example (the paper's data, ``datasets/paper/project.toml``)::

    ins = "table4_ins.csv"
    photo = "table5_photo.csv"
    crs = "EPSG:31466"
    system = "bluh"
    frame = "tangent"
    origin = [2580116.0, 5700085.0, 107.0]
    ins_angle_unit = "deg"
    photo_angle_unit = "gon"
    method = "linear"
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
from dataclasses import dataclass

from dgeo_graph.errors import InputError
from dgeo_graph.estimate.options import ROBUST_KERNELS
from dgeo_graph.estimate.statistics import SNOOPING_LEVELS
from dgeo_graph.geometry.frames import OBJECT_FRAMES
from dgeo_graph.georef.camera import CAMERA_MODELS, MOUNTINGS_DEG
from dgeo_graph.georef.misalignment import MISALIGNMENT_MODELS
from dgeo_graph.io.formats import FORMATS
from dgeo_graph.units import ANGLE_UNITS
from dgeo_graph.values import finite_numbers

#: the choice lists of the settings that are not defined by the layer that owns them
METHODS = ("linear", "nonlinear")
TRAJECTORY_FORMATS = ("sbet", "csv")
UNITS = ANGLE_UNITS
#: what the integrated bundle may estimate (setting 'estimate'): the calibration and the camera's
#: intrinsics (self-calibration: dgeo_graph.estimate.bundle.selfcal); default the first two
ESTIMATE_CHOICES = ("misalignment", "lever-arm", "focal", "principal-point", "radial", "tangential", "affinity", "latency")
ESTIMATE_DEFAULT = ("misalignment", "lever-arm")
#: the bundle's start values (setting 'start'): a COLMAP model's poses and points, or the INS/GNSS chain
START_CHOICES = ("sfm", "ins")
#: the GNSS bias parameters of the bundle (setting 'gnss_bias'; dgeo_graph.estimate.bundle.gnss_bias)
GNSS_BIAS_CHOICES = ("none", "block", "strip", "strip-drift")
#: the camera files dgeo bundle writes (setting 'camera_out_format')
CAMERA_OUT_FORMATS = ("metashape-xml", "ign-sensor")


@dataclass(frozen=True)
class Settings:
    """Every setting of the ``dgeo`` commands, typed; None where not given."""

    ins: str | None = None
    photo: str | None = None
    crs: str | None = None
    system: str | None = None
    frame: str = "tangent"
    origin: tuple | None = None
    method: str = "linear"
    ins_angle_unit: str = "deg"
    ins_system: str | None = None  # the INS file holds this system's angles instead of roll/pitch/heading
    photo_angle_unit: str = "gon"
    misalignment: tuple | None = None
    misalignment_unit: str = "deg"
    misalignment_model: str = "exact"
    calibration: str | None = None
    output: str | None = None
    truth: str | None = None
    # nonlinear estimator
    ins_sigma: tuple | None = None
    ins_sigma_unit: str = "deg"
    photo_sigma: tuple | None = None
    photo_sigma_unit: str = "gon"
    robust: str | None = None
    robust_threshold: float | None = None
    exclude_blunders: bool = False
    blunder_threshold: float | None = None
    snooping_level: str | None = None  # None: the estimator's default (block)
    # trajectories and exports
    trajectory: str | None = None
    events: str | None = None
    format: str | None = None
    latency: float | None = None
    max_gap: float | None = None
    to: str | None = None
    # the integrated bundle and direct georeferencing (dgeo bundle, dgeo georef)
    observations: tuple | None = None  # one path or several (tie and control measurements in separate files)
    points: tuple | None = None
    points_crs: str | None = None  # the points file's CRS (default setting 'crs'): docs/heights.md
    geoid_undulation: float | None = None  # N [m] of the points file's orthometric heights, h = H + N
    camera: object | None = None  # a georef.camera.Camera
    cameras: object | None = None  # a rig's cameras: a cameras file (path) or the [[camera]] tables (io.cameras.CameraSpec tuple)
    camera_file: str | None = None  # a camera file (IGN sensor XML, Metashape calibration XML, an OPF project)
    observations_format: str | None = None  # None: recognised by extension or content (io.formats)
    points_format: str | None = None
    photo_format: str | None = None
    ins_format: str | None = None
    check_codes: tuple = ()  # IGN .app point codes whose points are check points
    point_sigma: tuple | None = None  # [m] E, N, U of points from files without sigmas (IGN .app)
    camera_out: str | None = None  # dgeo bundle: the adjustment's camera written as a camera file
    camera_out_format: str = "metashape-xml"
    image_sigma: float = 0.5
    position_sigma: tuple | None = None
    lever_arm: tuple | None = None
    lever_arm_sigma: tuple | None = None  # dgeo georef: the σ [m] of setting 'lever_arm' in the error budget
    estimate: tuple = ESTIMATE_DEFAULT
    mounting: int = 0
    eo: str | None = None
    points_out: str | None = None
    # the bundle on a COLMAP sparse model (instead of observations and camera), its output model
    colmap: str | None = None
    colmap_out: str | None = None
    require_all_ins: bool = False
    apply_gnss_bias: bool = False  # dgeo georef: also apply the calibration's GNSS shifts per strip
    start: str | None = None  # None: sfm with setting 'colmap', else ins
    threads: int | None = None  # the bundle's threads; None: the machine's cores
    gnss_bias: str = "none"  # dgeo bundle: GNSS shift per block or strip, and drift per strip
    # a project's metadata (batch stability tables): when (ISO 8601 text) and which system
    date: str | None = None
    system_id: str | None = None
    #: the keys the project file or the flags set (the rest are defaults): lets a command
    #: tell "the user asked for deg" from "deg by default"
    given: frozenset = dataclasses.field(default=frozenset(), compare=False, repr=False)
    #: the keys the command line set (flags win over the project file)
    flags: frozenset = dataclasses.field(default=frozenset(), compare=False, repr=False)
    #: the project file the settings came from (absolute), if any: never an output
    project: str | None = dataclasses.field(default=None, compare=False)


#: key -> (kind, choices); kinds: path, paths (one or several), str, float, triple, bool, codes (a list of texts), count (a whole number ≥ 1)
SCHEMA = {
    "ins": ("path", None),
    "photo": ("path", None),
    "crs": ("str", None),
    "system": ("str", None),
    "frame": ("str", OBJECT_FRAMES),
    "origin": ("triple", None),
    "method": ("str", METHODS),
    "ins_angle_unit": ("str", UNITS),
    "ins_system": ("str", None),
    "photo_angle_unit": ("str", UNITS),
    "misalignment": ("triple", None),
    "misalignment_unit": ("str", UNITS),
    "misalignment_model": ("str", MISALIGNMENT_MODELS),
    "calibration": ("path", None),
    "output": ("path", None),
    "truth": ("path", None),
    "ins_sigma": ("triple", None),
    "ins_sigma_unit": ("str", UNITS),
    "photo_sigma": ("triple", None),
    "photo_sigma_unit": ("str", UNITS),
    "robust": ("str", tuple(ROBUST_KERNELS)),
    "robust_threshold": ("float", None),
    "exclude_blunders": ("bool", None),
    "blunder_threshold": ("float", None),
    "snooping_level": ("str", SNOOPING_LEVELS),
    "gnss_bias": ("str", GNSS_BIAS_CHOICES),
    "trajectory": ("path", None),
    "events": ("path", None),
    "format": ("str", TRAJECTORY_FORMATS),
    "latency": ("float", None),
    "max_gap": ("float", None),
    "to": ("str", None),
    "observations": ("paths", None),
    "points": ("paths", None),
    "points_crs": ("str", None),
    "geoid_undulation": ("float", None),
    "camera": ("camera", None),
    "cameras": ("cameras", None),
    "camera_file": ("path", None),
    "observations_format": ("str", FORMATS["observations"]),
    "points_format": ("str", FORMATS["points"]),
    "photo_format": ("str", FORMATS["photo"]),
    "ins_format": ("str", FORMATS["ins"]),
    "check_codes": ("codes", None),
    "point_sigma": ("triple", None),
    "camera_out": ("path", None),
    "camera_out_format": ("str", CAMERA_OUT_FORMATS),
    "image_sigma": ("positive", None),
    "position_sigma": ("triple", None),
    "lever_arm": ("triple", None),
    "lever_arm_sigma": ("triple", None),
    "estimate": ("estimate", ESTIMATE_CHOICES),
    "mounting": ("mounting", MOUNTINGS_DEG),
    "eo": ("path", None),
    "points_out": ("path", None),
    "colmap": ("path", None),
    "colmap_out": ("path", None),
    "require_all_ins": ("bool", None),
    "apply_gnss_bias": ("bool", None),
    "start": ("str", START_CHOICES),
    "threads": ("count", None),
    "date": ("date", None),
    "system_id": ("str", None),
}
assert set(SCHEMA) == {f.name for f in dataclasses.fields(Settings)} - {"given", "flags", "project"}


def _check(where: str, key: str, value, *, base_dir: str | None = None):
    kind, choices = SCHEMA[key]
    if kind in ("path", "str"):
        if not isinstance(value, str) or not value:
            raise InputError(f"{where}: key {key!r} must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            raise InputError(f"{where}: key {key!r} is {value!r}; expected one of {', '.join(choices)}")
        if kind == "path" and base_dir is not None and not os.path.isabs(value):
            value = os.path.normpath(os.path.join(base_dir, value))
        return value
    if kind == "paths":
        return _paths(where, key, value, base_dir)
    if kind == "codes":
        items = value.split(",") if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)) or not all(isinstance(c, (str, int)) and not isinstance(c, bool) and str(c).strip() for c in items):
            raise InputError(f"{where}: key {key!r} must be a comma list (or a list) of point codes, got {value!r}", key=key)
        return tuple(str(c).strip() for c in items)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{where}: key {key!r} must be a finite number, got {value!r}")
        return float(value)
    if kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"{where}: key {key!r} must be true or false, got {value!r}")
        return value
    if kind == "triple":
        return finite_numbers(value, 3, what=f"{where}: key {key!r}", key=key, text=False)
    if kind == "date":  # ISO 8601 text or a TOML date/date-time, kept as ISO 8601 text
        text = value.isoformat() if isinstance(value, datetime.date) else value
        try:
            datetime.datetime.fromisoformat(text)
        except (TypeError, ValueError):
            raise InputError(
                f"{where}: key {key!r} must be an ISO 8601 date or date-time (2001-06-14, 2001-06-14T10:30:00+00:00), got {value!r}", key=key
            ) from None
        return text
    if kind == "positive":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise InputError(f"{where}: key {key!r} must be a positive number, got {value!r}", key=key)
        return float(value)
    if kind == "mounting":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value not in choices:
            raise InputError(f"{where}: key {key!r} is {value!r}; expected one of {', '.join(map(str, choices))} (degrees)", key=key)
        return int(value)
    if kind == "count":
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{where}: key {key!r} must be a whole number of at least 1, got {value!r}", key=key)
        return value
    if kind == "estimate":
        return _estimate(where, key, value, choices)
    if kind == "camera":
        return camera_of(where, value)
    if kind == "cameras":
        from dgeo_graph.io.cameras import CameraSpec, camera_specs

        if isinstance(value, str) and value:
            return os.path.normpath(os.path.join(base_dir, value)) if base_dir is not None and not os.path.isabs(value) else value
        if isinstance(value, tuple) and value and all(isinstance(v, CameraSpec) for v in value):
            return value
        return camera_specs(where, value)
    raise AssertionError(kind)


def _paths(where: str, key: str, value, base_dir) -> tuple:
    """One path (text) or a list of them, each made absolute against ``base_dir``."""
    items = [value] if isinstance(value, (str, os.PathLike)) else value
    if not isinstance(items, (list, tuple)) or not items or not all(isinstance(v, (str, os.PathLike)) and os.fspath(v) for v in items):
        raise InputError(f"{where}: key {key!r} must be a path or a list of paths, got {value!r}", key=key)
    out = tuple(os.fspath(v) for v in items)
    if base_dir is not None:
        out = tuple(v if os.path.isabs(v) else os.path.normpath(os.path.join(base_dir, v)) for v in out)
    return out


def _estimate(where: str, key: str, value, choices) -> tuple:
    """A comma list (text) or a list of names out of ``choices``; "none" (alone) for nothing.
    An empty value or name ("", [], "misalignment,") is refused: it is no way to say "none"."""
    names = value.replace(" ", "").split(",") if isinstance(value, str) else value
    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise InputError(f"{where}: key {key!r} must be a list of names out of {', '.join(choices)}, got {value!r}", key=key)
    expected = f"expected a comma list of {', '.join(choices)} (each once), or none to estimate nothing"
    if not names or all(not n for n in names):
        raise InputError(f"{where}: key {key!r} is empty ({value!r}); {expected}", key=key)
    if "" in names:
        raise InputError(f"{where}: key {key!r} is {value!r}, with an empty name; {expected}", key=key)
    if "none" in names:
        if len(names) > 1:
            raise InputError(f"{where}: key {key!r} is {value!r}: none means nothing, and may not stand with other names; {expected}", key=key)
        return ()
    bad = [n for n in names if n.partition("@")[0] not in choices or n.endswith("@")]
    if bad or len(set(names)) != len(names):
        raise InputError(f"{where}: key {key!r} is {value!r}; {expected} (name@camera: for one camera of a rig)", key=key)
    return tuple(n for n in choices if n in names) + tuple(n for n in names if "@" in n)


#: the keys of a project file's [camera] table
CAMERA_KEYS = ("width", "height", "focal", "cx", "cy", "model", "k1", "k2", "p1", "p2", "k3", "b1", "b2")


def camera_of(where: str, value):
    """A :class:`~dgeo_graph.georef.camera.Camera` from ``W,H,F[,CX,CY]`` (text or a list of
    numbers, pixels) or a ``[camera]`` table; an InputError naming ``where`` otherwise."""
    from dgeo_graph.georef.camera import Camera

    if isinstance(value, Camera):
        return value
    if isinstance(value, dict):
        unknown = [k for k in value if k not in CAMERA_KEYS]
        if unknown:
            raise InputError(f"{where}: unknown key {unknown[0]!r} in [camera] (known keys: {', '.join(CAMERA_KEYS)})", key="camera")
        missing = [k for k in ("width", "height", "focal") if k not in value]
        if missing:
            raise InputError(f"{where}: [camera] needs {', '.join(missing)} (pixels)", key="camera")
        model = value.get("model", "pinhole")
        if model not in CAMERA_MODELS:
            raise InputError(f"{where}: [camera] model is {model!r}; expected one of {', '.join(CAMERA_MODELS)}", key="camera")
        fields = {}
        for k, v in value.items():
            if k == "model":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"{where}: [camera] {k} must be a finite number, got {v!r}", key="camera")
            fields[k] = float(v)
        args = dict(fields, model=model)
    else:
        text = isinstance(value, str)
        count = len(value.split(",")) if text else (len(value) if isinstance(value, (list, tuple)) else 3)
        numbers = finite_numbers(value, 5 if count == 5 else 3, what=f"{where}: key 'camera'", key="camera", names="W,H,F[,CX,CY] [px]")
        args = dict(zip(("width", "height", "focal", "cx", "cy"), numbers))
    for name in ("width", "height"):
        if args[name] != int(args[name]):
            raise InputError(f"{where}: camera {name} must be a whole number of pixels, got {args[name]:g}", key="camera")
    try:
        return Camera(**args)
    except InputError as exc:
        raise InputError(f"{where}: {exc}", key="camera") from None


_COMMON = ("crs", "system", "frame", "origin", "ins_angle_unit", "ins_system", "photo_angle_unit", "output")
NONLINEAR_KEYS = (
    "ins_sigma",
    "ins_sigma_unit",
    "photo_sigma",
    "photo_sigma_unit",
    "robust",
    "robust_threshold",
    "exclude_blunders",
    "blunder_threshold",
    "snooping_level",
)
_TRAJECTORY = ("trajectory", "events", "format", "latency", "max_gap")
_IMAGES = (
    "ins",
    "observations",
    "points",
    "points_crs",
    "geoid_undulation",
    "camera",
    "cameras",
    "image_sigma",
    "ins_sigma",
    "ins_sigma_unit",
    "position_sigma",
    "mounting",
    "camera_file",
    "observations_format",
    "points_format",
    "ins_format",
    "check_codes",
    "point_sigma",
)

#: the settings each command takes (a project file may hold others: a command ignores them)
COMMAND_KEYS = {
    "calibrate": ("ins", "photo", "method", *_COMMON, *NONLINEAR_KEYS, *_TRAJECTORY, "require_all_ins", "photo_format", "ins_format"),
    "convert": (
        "ins",
        "misalignment",
        "misalignment_unit",
        "misalignment_model",
        "calibration",
        *_COMMON,
        *_TRAJECTORY,
        "to",
        "ins_format",
        "observations",
        "observations_format",
        "camera_file",
    ),
    "compare": ("ins", "photo", "truth", *_COMMON, *NONLINEAR_KEYS, "require_all_ins", "photo_format", "ins_format"),
    "bundle": (
        *_IMAGES,
        *_COMMON,
        *_TRAJECTORY,
        "lever_arm",
        "misalignment",
        "misalignment_unit",
        "estimate",
        "eo",
        "points_out",
        "robust",
        "robust_threshold",
        "blunder_threshold",
        "snooping_level",
        "exclude_blunders",
        "gnss_bias",
        "colmap",
        "colmap_out",
        "require_all_ins",
        "start",
        "threads",
        "camera_out",
        "camera_out_format",
    ),
    "georef": (*_IMAGES, *_COMMON, *_TRAJECTORY, "calibration", "points_out", "lever_arm", "lever_arm_sigma", "apply_gnss_bias"),
}
COMMAND_KEYS["convert"] += ("lever_arm", "mounting")
# the photo angles of calibrate and compare are of a camera turned by setting 'mounting'
COMMAND_KEYS["calibrate"] += ("mounting",)
COMMAND_KEYS["compare"] += ("mounting",)

#: the commands whose settings a project file may hold in a table of their own
#: (``[calibrate]``, ``[convert]``, ``[compare]``); a table's keys override the top level's
COMMANDS = tuple(COMMAND_KEYS)

#: keys that a project file may hold only inside a command's table: one command's result
#: must never be written where another's is
PER_COMMAND_ONLY = ("output",)


def check_value(where: str, key: str, value, *, base_dir: str | None = None):
    """``value`` of setting ``key`` checked against :data:`SCHEMA` (paths made absolute
    against ``base_dir``); InputError naming ``where`` and the key otherwise."""
    if key not in SCHEMA:
        raise InputError(f"{where}: unknown key {key!r} (known keys: {', '.join(SCHEMA)})", key=key)
    return _check(where, key, value, base_dir=base_dir)


def resolve(project: dict, flags: dict) -> Settings:
    """Project values overlaid by the flags that were given (flags win)."""
    merged = dict(project)
    from_flags = set()
    for key, value in flags.items():
        if value is None:
            continue
        merged[key] = _check("command line", key, value) if SCHEMA[key][0] != "path" else os.fspath(value)
        if SCHEMA[key][0] == "paths":
            merged[key] = _paths("command line", key, value, None)
        from_flags.add(key)
    # a misalignment source given on the command line replaces the project's, with its unit
    # and model (a RESULT.json carries both): flags win over the project file
    if "calibration" in from_flags:
        for key in ("misalignment", "misalignment_unit", "misalignment_model"):
            if key not in from_flags:
                merged.pop(key, None)
    if "misalignment" in from_flags and "calibration" not in from_flags:
        merged.pop("calibration", None)
    # a project's photo_sigma is in its own system's angle order: under another --system
    # with other angles (phi/omega/kappa vs yaw/pitch/roll) it would be misread
    if "system" in from_flags and "photo_sigma" in project and "photo_sigma" not in from_flags and "system" in project:
        from dgeo_graph.conventions import get_any

        try:
            before, after = get_any(project["system"]).angle_names, get_any(merged["system"]).angle_names
        except (KeyError, ValueError):
            before = after = None  # an unknown system is reported where it is used
        if before != after:
            raise InputError(
                f"'photo_sigma' in the project file is in the order of its system {project['system']} "
                f"({', '.join(before)}); with setting 'system' = {merged['system']} ({', '.join(after)}) give setting 'photo_sigma' too"
            )
    return Settings(**merged, given=frozenset(merged), flags=frozenset(from_flags))
