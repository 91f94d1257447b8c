"""Angle conventions: the registry, the photogrammetric systems (BLUH, PATB) and the tools'
conventions (Pix4D/OPF, Metashape, OpenSfM, DJI, yaw/pitch/roll).

Importing this package registers every convention (no lazy import): ``get``, ``get_any``,
``names`` and ``all_names`` see them all.
"""

from dgeo_graph.conventions import tools  # noqa: F401  (registers the tools' conventions)
from dgeo_graph.conventions.photogrammetric import BLUH, PATB
from dgeo_graph.conventions.registry import (
    NAV_CONVENTIONS,
    PhotoConvention,
    all_names,
    get,
    get_any,
    get_nav,
    is_nav_convention,
    names,
    register,
    register_nav,
)

__all__ = [
    "NAV_CONVENTIONS",
    "PhotoConvention",
    "all_names",
    "get",
    "get_any",
    "get_nav",
    "is_nav_convention",
    "names",
    "register",
    "register_nav",
    "BLUH",
    "PATB",
    "tools",
]
