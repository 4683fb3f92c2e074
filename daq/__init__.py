"""Data acquisition: trajectories, recording sessions, recovery."""
