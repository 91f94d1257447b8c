"""Estimators: problems, the linear adjustment, the Python-driven LM, statistics, the angle-level graph, the bundle, compare, detect."""
