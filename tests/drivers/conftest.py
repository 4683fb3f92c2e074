from __future__ import annotations

import itertools
import math
from pathlib import Path

import canopen
import pytest

from drivers.bus import open_bus
from drivers.spec import BusSpec, JointSpec

ROOT = Path(__file__).resolve().parents[2]
GSK_EDS = ROOT / "fixtures" / "rh06" / "gsk_150sjtrg.eds"
THIRD_PARTY = Path("/work/shared/third_party/eds")

_counter = itertools.count()


@pytest.fixture
def channel(request) -> str:
    return f"dynid-test-{request.node.name}-{next(_counter)}"


@pytest.fixture
def master(channel):
    network = canopen.Network(open_bus(BusSpec("virtual", channel)))
    network.NOTIFIER_CYCLE = 0.05
    network.connect()
    yield network
    network.disconnect()


def joint(node_id: int = 1, **kw) -> JointSpec:
    base = dict(name=f"joint{node_id}", node_id=node_id, gear_ratio=12.0, kt_nm_per_a=1.33,
                counts_per_rev=131072, rated_torque_nm=10.0, rated_current_a=7.5,
                following_error_rad=0.05)
    base.update(kw)
    return JointSpec(**base)


def window_counts(j: JointSpec) -> int:
    return math.ceil(j.following_error_rad * j.counts_per_rev * j.gear_ratio / (2 * math.pi))
