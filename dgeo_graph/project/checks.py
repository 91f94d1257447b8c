"""The checks of a run's records that warn rather than refuse: the direction of travel
against the INS heading (:mod:`dgeo_graph.georef.consistency`), the records the matching of
INS and photo ids left out, and the warnings of a streamed conversion collected chunk by
chunk. Sentences name settings (``setting 'crs'``), never flags; nothing here prints.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def travel_warnings(ins) -> tuple:
    """The warning of INS records whose direction of travel disagrees with their heading
    (:func:`dgeo_graph.georef.consistency.records_travel_warning`: every record read, in time
    order), as a tuple (empty if none)."""
    from dgeo_graph.georef.consistency import records_travel_warning

    found = records_travel_warning(ins)
    return () if found is None else (found,)


def with_travel_warning(problem, ins):
    """``problem`` with the travel warning of ``ins`` (the whole INS file it was matched
    from, not only the photos' records) before its own warnings."""
    found = travel_warnings(ins)
    return dataclasses.replace(problem, warnings=(*found, *problem.warnings)) if found else problem


def matching_json(problem) -> dict:
    """The counts of the records the matching of INS and photo ids left out (RESULT.json,
    COMPARE.json): ``ins_records_unused`` (INS records without a photo: a whole flight's INS
    file), ``photos_without_ins`` (photos without an INS record, named in a warning)."""
    return {"ins_records_unused": int(problem.ins_records_unused), "photos_without_ins": len(problem.photos_without_ins)}


def matching_line(problem) -> str | None:
    """The summary's line on the records the matching left out (None when none was)."""
    unused, missing = problem.ins_records_unused, len(problem.photos_without_ins)
    if not (unused or missing):
        return None
    return f"{unused} INS record(s) without a photo not used; {missing} photo(s) without an INS record left out"


class StreamedWarnings:
    """The warnings of a streamed conversion (:func:`dgeo_graph.io.stream.convert_ins_csv`'s
    ``on_chunk``): the direction of travel over the chunks (they come in time order) and the
    photos near their convention's singularity (only those few kept, chunk by chunk); where
    the streamed pass gives up, the whole file's records follow and count alone. The same
    sentences as the whole file's."""

    def __init__(self):
        self.angles, self.ids, self.source = [], [], None
        self.travel, self.whole, self.travel_found = None, False, None

    def add(self, eo) -> None:
        from dgeo_graph.estimate.result import near_singular_rows
        from dgeo_graph.georef.consistency import TravelCheck, records_travel_warning

        if eo is None:  # the streamed pass gave up: the whole file follows
            self.angles, self.ids = [], []
            self.travel, self.whole = None, True
            return
        a = np.stack([eo.phi, eo.omega, eo.kappa], axis=-1)
        keep = near_singular_rows(eo.convention, a)
        self.source = f"{eo.ins.source}, as {eo.convention.name}"
        if keep.size:
            self.angles.append(a[keep])
            self.ids.extend(eo.ids[int(i)] for i in keep)
        ins = eo.ins
        if self.whole:
            self.travel_found = records_travel_warning(ins)
            return
        if self.travel is None:
            self.travel = TravelCheck(ins.position_crs.ellipsoid)
            self.travel_source, self.ordered_by = ins.source, "file order" if ins.time is None else "time"
        self.travel.add(ins.ids, ins.lat, ins.lon, ins.heading)

    def warnings(self, conv) -> tuple:
        """The direction of travel's warning, then the near-singular photos' (each if any)."""
        from dgeo_graph.estimate.result import near_singular_warning

        travel = self.travel_found if self.whole or self.travel is None else self.travel.warning(self.travel_source, self.ordered_by)
        near = near_singular_warning(conv, np.concatenate(self.angles), self.ids, self.source) if self.ids else None
        return tuple(w for w in (travel, near) if w)
