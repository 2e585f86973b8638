"""The evaluations: the simulator's truth they score against, their runs and their reports."""
