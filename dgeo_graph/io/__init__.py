"""Files: CSV tables and the atomic writer, INS/photo/EO files, result JSON, trajectory
readers (SBET, CSV, events), exports for other tools."""
