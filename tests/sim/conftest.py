from __future__ import annotations

from collections.abc import Iterator

import pytest

from drivers.spec import BusSpec, JointSpec
from tests.sim.helpers import Master, channel_name


def joint(i: int, **kw: object) -> JointSpec:
    args: dict[str, object] = dict(
        name=f"joint{i}",
        node_id=i,
        gear_ratio=12.0,
        kt_nm_per_a=1.33,
        counts_per_rev=131072,
        rated_torque_nm=10.0,
        rated_current_a=7.5,
    )
    args.update(kw)
    return JointSpec(**args)  # type: ignore[arg-type]


@pytest.fixture
def channel() -> str:
    return channel_name()


@pytest.fixture
def bus(channel: str) -> BusSpec:
    return BusSpec("virtual", channel)


@pytest.fixture
def master(channel: str) -> Iterator[Master]:
    m = Master(channel)
    yield m
    m.close()
