"""Consistency of positions and headings: the direction of travel against the INS heading.

An aircraft flies forwards, its nose within a few degrees of its course over ground (the
crab angle a crosswind forces on it stays within about 5-15 deg for a survey aircraft). A
file whose positions or headings were read with a wrong convention breaks this: latitude
and longitude (or easting and northing) swapped mirror the course about the north-east
diagonal, a heading counted from another reference or with the other sign is turned or
mirrored against the course. Every command that reads positions and headings runs this
check on its INS records and gives one warning (never an error: a helicopter or a UAV may
crab more, or fly sideways) when the check fails.

The rule (:func:`travel_warning`; the constants below):

* **pairs**: consecutive exposures ordered by time where the records have times (a stable
  sort: equal times keep the file order), else in file order;
* **course** of a pair: the true azimuth (from true north, clockwise) of the second
  position seen from the first, from the geodetic latitudes and longitudes on the CRS's
  ellipsoid: east and north differences at the pair's mid-latitude (the meridian and
  prime-vertical radii of curvature), i.e. the azimuth at the pair's middle; it agrees with
  the mean of pyproj.Geod's forward and reversed back azimuths within 0.01 deg for pairs
  under 10 km (``tests/test_travel.py``). True north, as the ARINC 705 heading; a grid
  bearing differs by the meridian convergence, a few degrees at most, small against the
  limit;
* **heading** of a pair: the circular mean of its two exposures' headings;
* a pair has a course when its two positions are at least :data:`MIN_BASE_M` apart (static
  or hovering data, GNSS noise: no course, never a warning);
* a pair is on a **straight line** when it and both its neighbouring pairs have a course
  and the course changes by at most :data:`STRAIGHT_DEG` from the pair before and to the
  pair after (turns, the first and last pair of a line and the first and last pair of the
  file are skipped);
* the **crab angle** of a straight pair is course minus heading, wrapped to [-180, 180);
  the pair **disagrees** when |crab| > :data:`CRAB_LIMIT_DEG` (tested as cos(crab) <
  cos(limit), as the course's change is as cos(change) >= cos(:data:`STRAIGHT_DEG`));
* a **warning** when at least :data:`MIN_DISAGREEING_PAIRS` straight pairs disagree, they
  are at least :data:`MIN_DISAGREEING_FRACTION` of the straight pairs (one outlier pair, a
  heading blunder on one photo, is no mix-up), and the straight pairs are at least
  :data:`MIN_STRAIGHT_SHARE` of the pairs with a course (else the positions, in this order,
  form no flight lines: shuffled records, several flights interleaved, or a course too
  noisy; the few pairs straight by chance say nothing). It names the photos of the pairs
  that disagree (the first :data:`SHOWN_IDS` and their count) and, where the disagreement
  is systematic over all straight pairs (resultant length of the angles' unit vectors at
  least :data:`SYSTEMATIC_R`), what it looks like: a crab of about +-180 deg (the heading's
  reference reversed: an aircraft does not fly backwards), of about +-90 deg (easting and
  northing or latitude and longitude swapped, on lines of one direction; or a heading
  counted from east), another constant offset beyond the limit (another heading
  reference), or a course that mirrors the heading, course + heading nearly constant (about
  +90 deg: latitude/longitude or easting/northing swapped, or a counter-clockwise heading
  from east; about 0 deg: the heading's sign reversed).

What it cannot see: a mix-up that leaves the course on the heading for the lines flown. A
swap mirrors about the north-east diagonal, so lines flown north-east/south-west keep their
crab; a heading of the other sign mirrors about north-south, so lines flown north-south
keep theirs. A block with lines in two directions (strips and cross strips) shows both.

:class:`TravelCheck` accumulates the same rule over the chunks of a file given in order
(the streamed ``dgeo convert``): the same sentence as the whole file's. Vectorised, on the
unit vectors of course and heading (an arc tangent only for the pairs that disagree): about
0.07-0.09 s per million records (``docs/performance.md``).
"""

from __future__ import annotations

import math

import numpy as np

from dgeo_graph.geometry.geodesy import WGS84, Ellipsoid

#: shortest distance [m] between two exposures for their course to count (GNSS noise is
#: centimetres to a few decimetres; a static or lab data set moves less)
MIN_BASE_M = 10.0
#: largest change of course [deg] from the neighbouring pairs for a pair on a straight line
STRAIGHT_DEG = 5.0
#: largest |crab angle| [deg] (course over ground minus heading) that is no disagreement
CRAB_LIMIT_DEG = 30.0
#: fewest straight pairs that must disagree for a warning
MIN_DISAGREEING_PAIRS = 3
#: smallest share of the straight pairs that must disagree for a warning
MIN_DISAGREEING_FRACTION = 0.2
#: smallest share of the pairs with a course that must lie on straight lines: below it the
#: positions, in this order, do not form flight lines (records shuffled or of several
#: flights interleaved; a course too noisy), and the few pairs straight by chance say nothing
MIN_STRAIGHT_SHARE = 0.1
#: resultant length of the crab angles (or of course + heading) over the straight pairs
#: from which on the disagreement is called systematic (0.97: a spread of about +-14 deg)
SYSTEMATIC_R = 0.97
#: photo ids shown in the warning
SHOWN_IDS = 5

_TWO_PI = 2.0 * math.pi


def _wrap(a):
    """Angles [rad] wrapped to [-pi, pi)."""
    return np.remainder(np.asarray(a, dtype=float) + math.pi, _TWO_PI) - math.pi


def _east_north(lat, lon, ellipsoid: Ellipsoid) -> tuple:
    """(east, north) [m] (N-1,) from each position to the next: the differences of latitude
    and longitude at the pair's mid-latitude times the meridian and prime-vertical radii."""
    lat = np.asarray(lat, dtype=float)
    lon = np.asarray(lon, dtype=float)
    s = np.sin(0.5 * (lat[1:] + lat[:-1]))
    w = 1.0 - ellipsoid.e2 * s * s
    north = (ellipsoid.a * (1.0 - ellipsoid.e2)) * (lat[1:] - lat[:-1]) / (w * np.sqrt(w))
    east = ellipsoid.a * np.sqrt((1.0 - s * s) / w) * _wrap(lon[1:] - lon[:-1])
    return east, north


def courses(lat, lon, ellipsoid: Ellipsoid = WGS84) -> tuple:
    """(course [rad] (N-1,), distance [m] (N-1,)) of consecutive positions ``lat``, ``lon``
    [rad]: the true azimuth of each position seen from the one before, at the pair's
    mid-latitude on ``ellipsoid`` (module docstring), and the distance between them."""
    east, north = _east_north(lat, lon, ellipsoid)
    return np.arctan2(east, north), np.hypot(east, north)


def straight_pairs(lat, lon, heading, ellipsoid: Ellipsoid = WGS84) -> tuple:
    """The pairs of consecutive exposures in order, on unit vectors (no arc tangent): (straight
    (N-1,) bool: on a straight line (module docstring; the first and last pair never are),
    with a course (N-1,) bool, and four (N-1,) arrays: cos, sin of the crab angle (course
    minus the pair's heading) and of course plus heading; NaN where a pair has no course)."""
    east, north = _east_north(lat, lon, ellipsoid)
    d2 = east * east + north * north
    long = d2 >= MIN_BASE_M * MIN_BASE_M
    h = np.asarray(heading, dtype=float)
    ch, sh = np.cos(h), np.sin(h)
    hc, hs = ch[1:] + ch[:-1], sh[1:] + sh[:-1]  # the circular mean of the pair's two headings
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.sqrt(d2)
        cc, sc = north * inv, east * inv  # cos, sin of the course
        inv = 1.0 / np.sqrt(hc * hc + hs * hs)
        hc *= inv
        hs *= inv
    opposite = ~np.isfinite(inv)
    if opposite.any():  # (two headings half a turn apart: the first one's)
        hc[opposite], hs[opposite] = ch[:-1][opposite], sh[:-1][opposite]
    straight = np.zeros(east.shape, dtype=bool)
    if east.size >= 3:
        steady = cc[1:] * cc[:-1] + sc[1:] * sc[:-1] >= math.cos(math.radians(STRAIGHT_DEG))  # (N-2,): pair k to k+1
        straight[1:-1] = long[1:-1] & long[:-2] & long[2:] & steady[:-1] & steady[1:]
    return straight, long, (cc * hc + sc * hs, sc * hc - cc * hs, cc * hc - sc * hs, sc * hc + cc * hs)


class TravelCheck:
    """The rule of the module docstring accumulated over consecutive parts of one sequence
    of exposures given in order (:meth:`add`); :meth:`warning` gives the sentence (or None),
    the same as :func:`travel_warning` on the whole sequence in that order."""

    #: records kept from one part to the next: a pair's straightness needs the pair before it
    _TAIL = 3

    def __init__(self, ellipsoid: Ellipsoid = WGS84):
        self.ellipsoid = ellipsoid
        self._tail = None  # (ids, lat, lon, heading) of the last records seen
        self._offset = 0  # the sequence index of the tail's first record
        self.with_course = 0  # pairs judged (all but the sequence's first and last) with a course
        self.straight = 0
        self.disagreeing = 0
        self.photos = 0  # photos of the disagreeing pairs
        self.shown = []  # the first SHOWN_IDS of them, in order
        self._last_flagged = -1  # sequence index of the last photo counted
        self._sums = np.zeros(4)  # cos, sin of the crab and of course + heading over the straight pairs
        self._crab_range = [math.inf, -math.inf]  # of the disagreeing pairs [rad]

    def add(self, ids, lat, lon, heading) -> None:
        """The next records of the sequence: ``ids`` (n,) (any sequence: only the few named
        are looked up), ``lat``, ``lon``, ``heading`` [rad] (n,)."""
        lat, lon, heading = (np.asarray(a, dtype=float) for a in (lat, lon, heading))
        n = len(lat)
        tail_ids = []
        if self._tail is not None:
            tail_ids = self._tail[0]
            lat, lon, heading = (np.concatenate([t, a]) for t, a in zip(self._tail[1:], (lat, lon, heading)))

        def id_of(k):
            return tail_ids[k] if k < len(tail_ids) else ids[k - len(tail_ids)]

        if len(lat) >= 2:
            self._pairs(id_of, lat, lon, heading)
        keep = max(len(lat) - self._TAIL, 0)
        self._offset += keep
        self._tail = ([id_of(k) for k in range(keep, len(tail_ids) + n)], lat[keep:], lon[keep:], heading[keep:])

    def _pairs(self, id_of, lat, lon, heading) -> None:
        straight, long, angles = straight_pairs(lat, lon, heading, self.ellipsoid)
        # pair 0 was judged with the part before (or is the sequence's first); the last waits for its successor
        straight[0] = straight[-1] = False
        self.with_course += int(np.count_nonzero(long[1:-1]))
        index = np.flatnonzero(straight)
        if not index.size:
            return
        self.straight += int(index.size)
        self._sums += [np.sum(a, where=straight) for a in angles]
        bad = np.flatnonzero(straight & (angles[0] < math.cos(math.radians(CRAB_LIMIT_DEG))))
        if not bad.size:
            return
        self.disagreeing += int(bad.size)
        crab = np.arctan2(angles[1][bad], angles[0][bad])
        self._crab_range = [min(self._crab_range[0], float(crab.min())), max(self._crab_range[1], float(crab.max()))]
        flagged = np.zeros(len(lat), dtype=bool)
        flagged[bad] = flagged[bad + 1] = True  # the two photos of each disagreeing pair
        rows = np.flatnonzero(flagged)
        rows = rows[rows + self._offset > self._last_flagged]  # (a photo is counted once)
        if not rows.size:  # pragma: no cover (a new disagreeing pair always brings a photo not seen)
            return
        self.photos += int(rows.size)
        self._last_flagged = int(rows[-1]) + self._offset
        self.shown += [str(id_of(int(k))) for k in rows[: max(SHOWN_IDS - len(self.shown), 0)]]

    def warning(self, source: str = "<memory>", ordered_by: str = "time") -> str | None:
        """The warning (module docstring) or None; ``ordered_by``: 'time' or 'file order',
        what the sequence was ordered by (said in the sentence)."""
        n, bad = self.straight, self.disagreeing
        if bad < MIN_DISAGREEING_PAIRS or bad < MIN_DISAGREEING_FRACTION * n or n < MIN_STRAIGHT_SHARE * self.with_course:
            return None
        shown = ", ".join(self.shown) + (f" and {self.photos - len(self.shown)} more" if self.photos > len(self.shown) else "")
        order = "ordered by time" if ordered_by == "time" else "in file order: no time column"
        return (
            f"{source}: the direction of travel disagrees with the INS heading on {bad} of {n} straight-line pairs of "
            f"consecutive exposures ({order}): crab angle (course over ground minus heading) beyond +-{CRAB_LIMIT_DEG:g} deg; "
            f"{self._pattern()}; {self.photos} photo(s): {shown}. Check the position columns (latitude/longitude or easting/northing "
            f"swapped?), setting 'crs' and the heading's reference and sign (a helicopter or UAV may crab more: a warning, not an error)"
        )

    def _pattern(self) -> str:
        """What the disagreement looks like over all straight pairs."""
        n = max(self.straight, 1)
        cc, sc, cs, ss = self._sums / n
        r_crab, r_sum = math.hypot(cc, sc), math.hypot(cs, ss)
        crab, total = math.degrees(math.atan2(sc, cc)), math.degrees(math.atan2(ss, cs))
        if r_crab >= SYSTEMATIC_R and abs(crab) > CRAB_LIMIT_DEG:
            if abs(crab) >= 150.0:
                why = "the heading's reference reversed (an aircraft does not fly backwards), or, on lines that all run east-west, a heading of the other sign"
            elif 60.0 <= abs(crab) <= 120.0:
                why = "easting/northing or latitude/longitude swapped (on lines of one direction), or a heading counted from east"
            else:
                why = "a heading counted from another reference than north"
            shown = f"180 deg (mean {crab:+.0f} deg)" if abs(crab) >= 150.0 else f"{crab:+.0f} deg"
            return f"systematic: a crab of about {shown} on every straight line: {why}"
        if r_sum >= SYSTEMATIC_R:
            if abs(abs(total) - 90.0) <= 30.0:
                why = (
                    "latitude/longitude or easting/northing swapped (a mirror about the north-east diagonal), or a heading counted counter-clockwise from east"
                )
            elif abs(total) <= 30.0:
                why = "a heading of the other sign (counted counter-clockwise), or the easting's sign reversed"
            elif abs(total) >= 150.0:
                why = "a heading of the other sign turned by 180 deg, or the northing's sign reversed"
            else:
                why = f"a mirror about the {total / 2:+.0f} deg direction"
            return f"systematic: the course mirrors the heading (course + heading about {total:+.0f} deg on every straight line): {why}"
        low, high = (math.degrees(v) for v in self._crab_range)
        return f"not one systematic offset (the disagreeing crab angles lie between {low:+.0f} and {high:+.0f} deg)"


def travel_order(time, n: int) -> tuple:
    """(order (n,), 'time' or 'file order'): the records' indices by time (a stable sort;
    ``time`` None: the file order)."""
    if time is None:
        return np.arange(n), "file order"
    return np.argsort(np.asarray(time, dtype=float), kind="stable"), "time"


class _Reordered:
    """``ids`` seen in ``order`` (only the few ids a warning names are looked up)."""

    def __init__(self, ids, order):
        self.ids, self.order = ids, order

    def __getitem__(self, k):
        return self.ids[int(self.order[k])]


def travel_warning(ids, lat, lon, heading, time=None, *, source: str = "<memory>", ellipsoid: Ellipsoid = WGS84) -> str | None:
    """The direction of travel between consecutive exposures against the INS heading (module
    docstring): one sentence naming the photos, or None. ``ids`` (N,); ``lat``, ``lon``,
    ``heading`` [rad] (N,), the heading true (ARINC 705); ``time`` (N,) [s] or None (file
    order); ``source``: the file named in the sentence."""
    lat, lon, heading = (np.asarray(a, dtype=float) for a in (lat, lon, heading))
    order, ordered_by = travel_order(time, len(lat))
    check = TravelCheck(ellipsoid)
    if ordered_by == "time":
        check.add(_Reordered(ids, order), lat[order], lon[order], heading[order])
    else:
        check.add(ids, lat, lon, heading)
    return check.warning(source, ordered_by)


def records_travel_warning(ins) -> str | None:
    """:func:`travel_warning` of INS records (:class:`~dgeo_graph.records.InsRecords`: their
    ids, geodetic positions on their CRS's ellipsoid, headings, times and file)."""
    return travel_warning(ins.ids, ins.lat, ins.lon, ins.heading, ins.time, source=ins.source, ellipsoid=ins.position_crs.ellipsoid)
