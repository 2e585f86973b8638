"""flowgrasp apps: the CLI, the pick pipeline, the evaluations, the benchmark and the web UI."""
