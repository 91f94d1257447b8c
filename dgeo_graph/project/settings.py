"""Project files (TOML): the command's settings, typed, with flags overriding them.

A project file holds the same settings as the command-line flags, under the flags' names
with ``_`` for ``-`` (``ins_angle_unit = "deg"``). Paths are relative to the project
file's folder. An unknown key, a wrong type or a value outside its choices is an error
naming the key. Example (the paper's data, ``datasets/paper/project.toml``)::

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

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from dgeo_graph.geometry.frames import OBJECT_FRAMES
from dgeo_graph.errors import InputError

UNITS = ("deg", "gon", "rad")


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


#: key -> (kind, choices); kinds: path, str, float, triple, bool
SCHEMA = {
    "ins": ("path", None),
    "photo": ("path", None),
    "crs": ("str", None),
    "system": ("str", None),
    "frame": ("str", OBJECT_FRAMES),
    "origin": ("triple", None),
    "method": ("str", ("linear", "nonlinear")),
    "ins_angle_unit": ("str", UNITS),
    "photo_angle_unit": ("str", UNITS),
    "misalignment": ("triple", None),
    "misalignment_unit": ("str", UNITS),
    "misalignment_model": ("str", ("exact", "first-order")),
    "calibration": ("path", None),
    "output": ("path", None),
    "truth": ("path", None),
    "ins_sigma": ("triple", None),
    "ins_sigma_unit": ("str", UNITS),
    "photo_sigma": ("triple", None),
    "photo_sigma_unit": ("str", UNITS),
    "robust": ("str", ("huber", "cauchy")),
    "robust_threshold": ("float", None),
    "exclude_blunders": ("bool", None),
    "blunder_threshold": ("float", None),
    "trajectory": ("path", None),
    "events": ("path", None),
    "format": ("str", ("sbet", "csv")),
    "latency": ("float", None),
    "max_gap": ("float", None),
    "to": ("str", None),
}
assert set(SCHEMA) == {f.name for f in dataclasses.fields(Settings)} - {"given", "flags"}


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
        if (
            not isinstance(value, (list, tuple))
            or len(value) != 3
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value)
        ):
            raise InputError(f"{where}: key {key!r} must be a list of 3 numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise AssertionError(kind)


def load_project(path) -> dict:
    """Read a project file into {key: typed value}; paths made absolute."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such project file") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not a valid TOML project file ({exc})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text (UTF-8) TOML project file ({exc.reason} at byte {exc.start})") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a PROJECT.toml file") from None
    base = os.path.dirname(os.path.abspath(path))
    out = {}
    for key, value in data.items():
        if key not in SCHEMA:
            raise InputError(f"{path}: unknown key {key!r} (known keys: {', '.join(SCHEMA)})")
        out[key] = _check(path, key, value, base_dir=base)
    return out


def parse_triple(text: str, flag: str) -> tuple:
    parts = [p for p in text.replace(" ", "").split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"{flag}: expected three comma-separated numbers, got {text!r}") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise InputError(f"{flag}: expected three comma-separated finite numbers, got {text!r}")
    return values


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
