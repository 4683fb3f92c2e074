"""Joint-space trajectories: excitation (Fourier), joint moves, sampled tool paths, files.

Import-light: the heavy modules (``design``, ``cartesian``, ``plot``) are imported by
whoever needs them.
"""

from daq.traj.base import Trajectory
from daq.traj.fourier import FourierTrajectory
from daq.traj.io import load_trajectory, save_trajectory
from daq.traj.quintic import concatenate, point_to_point, rest
from daq.traj.sampled import SampledTrajectory

__all__ = [
    "FourierTrajectory",
    "SampledTrajectory",
    "Trajectory",
    "concatenate",
    "load_trajectory",
    "point_to_point",
    "rest",
    "save_trajectory",
]
