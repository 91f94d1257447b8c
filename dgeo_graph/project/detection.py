"""The convention detective on files: read an INS CSV and a bundle's angle CSV as raw
numbers and run :func:`dgeo_graph.estimate.detect.detect` on them."""

from __future__ import annotations

import numpy as np

from dgeo_graph.estimate.detect import PLAUSIBLE_NOISE_GON, AngleTable, detect
from dgeo_graph.io.files import read_ins_csv, read_photo_csv
from dgeo_graph.io.results import detection_json
from dgeo_graph.io.tables import read_table
from dgeo_graph.records import match_records
from dgeo_graph.units import from_rad, to_rad


def detect_files(ins_path, photo_path, crs, origin=None, noise_gon: float = PLAUSIBLE_NOISE_GON, require_all_ins: bool = False) -> dict:
    """Read an INS CSV and a photo CSV by their header names (angles as raw numbers), detect,
    and return DETECT.json's dict (with the files, the CRS, the records the matching left
    out and the warnings). ``noise_gon``: the plausible angle noise [gon]. The photos with
    an INS record are tried (INS records without a photo counted, photos without one left
    out with a warning; ``require_all_ins``: either is an error, as for calibrate)."""
    # 'gon' is the widest unit the readers accept (heading up to 400, phi/omega/kappa up to
    # 400): reading in it and converting back returns the raw numbers
    all_ins = read_ins_csv(ins_path, crs, "gon")
    header = read_table(photo_path).header
    columns = ("phi", "omega", "kappa")
    if not set(columns) <= set(header) and {"yaw", "pitch", "roll"} <= set(header):
        columns = ("yaw", "pitch", "roll")  # a tool's yaw/pitch/roll export, in that order
    all_photo = read_photo_csv(photo_path, "gon", columns)
    match = match_records(all_ins, all_photo, require_all_ins)
    ins, photo = all_ins.take(np.sort(match.ins_index)), all_photo.take(match.photo_index)  # (INS records in file order)
    raw_ins = from_rad(np.stack([ins.roll, ins.pitch, ins.heading], -1), "gon")
    raw_photo = from_rad(photo.angles, "gon")
    detection = detect(ins, AngleTable(photo.ids, raw_photo, photo.source), raw_ins, origin=origin, noise=float(to_rad(noise_gon, "gon")))
    report = detection_json(detection)
    report["ins_file"] = ins.source
    report["photo_file"] = photo.source
    report["crs"] = ins.position_crs.crs.to_string()
    report["ins_records_unused"] = len(match.ins_unused)
    report["photos_without_ins"] = len(match.photos_without_ins)
    report["warnings"] = list(_warnings(all_ins, all_photo, match, detection.best))
    return report


def _warnings(ins, photo, match, best) -> tuple:
    """The photos left out for want of an INS record; the direction of travel of every INS
    record against its heading read as the ``best`` candidate reads it (its INS angle unit,
    the heading negated where its variant says so)."""
    from dgeo_graph.georef.consistency import travel_warning

    found = []
    if match.photos_without_ins:
        missing = match.photos_without_ins
        shown = ", ".join(map(str, missing[:5])) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        found.append(
            f"{photo.source}: {len(missing)} photo(s) without an INS record in {ins.source} left out: {shown} (setting 'require_all_ins' refuses them)"
        )
    heading = to_rad(from_rad(ins.heading, "gon"), best.ins_angle_unit)  # the raw numbers in the unit detected
    if best.ins_variant == "heading-negated":
        heading = -heading
    reading = f"{ins.source} (its heading read in {best.ins_angle_unit}{', negated' if best.ins_variant == 'heading-negated' else ''}, as detected)"
    travel = travel_warning(ins.ids, ins.lat, ins.lon, heading, ins.time, source=reading, ellipsoid=ins.position_crs.ellipsoid)
    return tuple(found) + ((travel,) if travel else ())
