"""The one error hierarchy of dgeo-graph.

Every error the library raises for a reason a user can act on derives from
:class:`DgeoError`. Each carries structured fields besides its one-line message, so that a
front end can place it without parsing text:

* ``file``: the file the problem is in (a path as the user gave it), or None;
* ``line``, ``column``: 1-based line number and column name (or number) in that file;
* ``key``: the setting key (``"origin"``, ``"ins_sigma"``; the names of
  :class:`dgeo_graph.project.settings.Settings`) the problem is about;
* ``photo_id``: the photo it is about.

No message of the library names a command-line flag: where a setting is at fault the
error carries its ``key`` and the command line (:mod:`dgeo_graph.cli`) alone turns that into
the flag's name (``origin`` -> ``--origin``). All derive from :class:`ValueError` as well, so
code written against the earlier ``ValueError`` subclasses keeps working.

Hierarchy::

    DgeoError (ValueError)
      InputError            a file or setting that cannot be used as given
        DataError           records that contradict themselves (ids, shapes, sigmas)
      GeodesyError          a CRS or position the geodesy cannot handle faithfully
      ConventionError       an angle convention that cannot represent an attitude
        SingularAttitudeError   an Euler extraction at gimbal lock
      EstimationError       an adjustment that cannot be solved or is not determined
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DgeoError",
    "InputError",
    "DataError",
    "GeodesyError",
    "ConventionError",
    "SingularAttitudeError",
    "EstimationError",
]


class DgeoError(ValueError):
    """Base of every dgeo-graph error a user can act on; the message is one line."""

    def __init__(self, message: str = "", *, file=None, line=None, column=None, key=None, photo_id=None):
        super().__init__(message)
        self.file = file
        self.line = line
        self.column = column
        self.key = key
        self.photo_id = photo_id


class InputError(DgeoError):
    """A user's input (file or setting) that cannot be used: one line naming file, line, column
    or the setting key."""


class DataError(InputError):
    """Input data that cannot be used as given (the message names the file and the item)."""


class GeodesyError(DgeoError):
    """A CRS or position the geodesy cannot handle faithfully."""


class ConventionError(DgeoError):
    """An angle convention that cannot represent the attitude asked of it."""


class SingularAttitudeError(ConventionError):
    """An Euler-angle extraction met its singular (gimbal-lock) configuration; ``indices``
    are the offending entries of the input array."""

    def __init__(self, message: str, indices, **fields):
        super().__init__(message, **fields)
        self.indices = np.atleast_1d(np.asarray(indices))


class EstimationError(DgeoError):
    """An adjustment that cannot be solved: no gauge, an undetermined variable, a graph
    GTSAM cannot eliminate."""
