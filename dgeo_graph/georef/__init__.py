"""Direct georeferencing: misalignment models, the INS -> image chain, exterior orientation,
interpolation of trajectories to exposure events."""
