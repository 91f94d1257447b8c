"""Projects: typed settings, TOML project files, and the pipeline (settings -> problem ->
result -> files) that the command line and the batch runner call."""
