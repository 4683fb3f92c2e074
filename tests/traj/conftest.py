"""Shared fixtures for the trajectory tests: the RH06 model and its Table 1 limits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daq.limits import JointLimits, limits_for

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "rh06"
TABLE1_DDQ_DEG = (135.0, 135.0, 200.0, 200.0, 200.0, 200.0)


@pytest.fixture(scope="session")
def robot():  # type: ignore[no-untyped-def]
    from ident.model.robot import load_robot

    return load_robot(FIXTURES / "rh06.urdf")


@pytest.fixture(scope="session")
def table1(robot) -> JointLimits:  # type: ignore[no-untyped-def]
    return limits_for(robot, np.radians(TABLE1_DDQ_DEG))
