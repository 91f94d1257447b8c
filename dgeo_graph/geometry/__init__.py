"""Geometry: rotations (the conventions spec), quaternions, geodesy and CRSs (pyproj), object frames."""
