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
import math
import os
from dataclasses import dataclass

from dgeo_graph.geometry.frames import OBJECT_FRAMES
from dgeo_graph.errors import InputError

from dgeo_graph.factors import ROBUST_KERNELS
from dgeo_graph.estimate.statistics import SNOOPING_LEVELS
from dgeo_graph.georef.misalignment import MISALIGNMENT_MODELS
from dgeo_graph.units import ANGLE_UNITS
from dgeo_graph.values import finite_numbers

#: the choice lists of the settings that are not defined by the layer that owns them
METHODS = ("linear", "nonlinear")
TRAJECTORY_FORMATS = ("sbet", "csv")
UNITS = ANGLE_UNITS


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
    #: the keys the project file or the flags set (the rest are defaults): lets a command
    #: tell "the user asked for deg" from "deg by default"
    given: frozenset = dataclasses.field(default=frozenset(), compare=False, repr=False)
    #: the keys the command line set (flags win over the project file)
    flags: frozenset = dataclasses.field(default=frozenset(), compare=False, repr=False)
    #: the project file the settings came from (absolute), if any: never an output
    project: str | None = dataclasses.field(default=None, compare=False)


#: key -> (kind, choices); kinds: path, str, float, triple, bool
SCHEMA = {
    "ins": ("path", None),
    "photo": ("path", None),
    "crs": ("str", None),
    "system": ("str", None),
    "frame": ("str", OBJECT_FRAMES),
    "origin": ("triple", None),
    "method": ("str", METHODS),
    "ins_angle_unit": ("str", UNITS),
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
    "trajectory": ("path", None),
    "events": ("path", None),
    "format": ("str", TRAJECTORY_FORMATS),
    "latency": ("float", None),
    "max_gap": ("float", None),
    "to": ("str", None),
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
    raise AssertionError(kind)


_COMMON = ("crs", "system", "frame", "origin", "ins_angle_unit", "photo_angle_unit", "output")
NONLINEAR_KEYS = ("ins_sigma", "ins_sigma_unit", "photo_sigma", "photo_sigma_unit", "robust", "robust_threshold", "exclude_blunders", "blunder_threshold",
                  "snooping_level")
_TRAJECTORY = ("trajectory", "events", "format", "latency", "max_gap")

#: the settings each command takes (a project file may hold others: a command ignores them)
COMMAND_KEYS = {
    "calibrate": ("ins", "photo", "method", *_COMMON, *NONLINEAR_KEYS, *_TRAJECTORY),
    "convert": ("ins", "misalignment", "misalignment_unit", "misalignment_model", "calibration", *_COMMON, *_TRAJECTORY, "to"),
    "compare": ("ins", "photo", "truth", *_COMMON, *NONLINEAR_KEYS),
}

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
                f"({', '.join(before)}); with --system {merged['system']} ({', '.join(after)}) give --photo-sigma too"
            )
    return Settings(**merged, given=frozenset(merged), flags=frozenset(from_flags))
