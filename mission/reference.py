"""The scenario's reference trajectory, for the companion and for the metrics.

The evaluator itself lives in :mod:`t3link.trajectory` (the companion must not
import ``mission``); this module only builds it from a :class:`Scenario` and
writes the file that ``t3link --trajectory FILE`` reads, so that both sides
track and judge against the same numbers.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mission.scenario import Scenario
from t3link.trajectory import AXES, Trajectory, load_trajectory, save_trajectory
from t3link.types import Reference

__all__ = ["trajectory_of", "reference_at", "reference_arrays", "write_trajectory_file",
           "read_trajectory_file", "AXES"]


def trajectory_of(scenario: Scenario) -> Trajectory:
    """The scenario's trajectory (start = initial position and yaw)."""
    return scenario.trajectory


def reference_at(scenario: Scenario, t: float) -> Reference:
    """Reference (m NED, rad, m/s) at vehicle time ``t`` s."""
    return scenario.trajectory.at(t)


def reference_arrays(traj: Trajectory, t: np.ndarray) -> dict[str, np.ndarray]:
    """Columns ``x_ref, y_ref, z_ref, yaw_ref`` at the times ``t`` (s)."""
    s = traj.sample(t)
    return {f"{ax}_ref": s[:, i] for i, ax in enumerate(AXES)}


def write_trajectory_file(scenario: Scenario, path: str | Path) -> Path:
    """Write the scenario's trajectory as JSON for the companion."""
    return save_trajectory(scenario.trajectory, path)


def read_trajectory_file(path: str | Path) -> Trajectory:
    return load_trajectory(path)
