"""Fixtures of the fleet tests: one local Dask cluster of two workers, one simulated fleet.

The fleet: 4 robots × 10 days at 25 Hz along the shipped fourier5 trajectory
(``daq sim fleet``'s demo events: robot 2's joint 2 friction rising 3 %/day from day
6, robot 3 carrying a 4 kg tool from day 7; robots 1 and 4 steady), identified once
on the cluster for the module tests that read its results.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

#: the simulated fleet of the tests
ROBOTS, DAYS, RATE_HZ = 4, 10, 25.0


@pytest.fixture(scope="package")
def cluster():
    """A local Dask cluster of two single-threaded worker processes (a DaskRunner), closed
    when the fleet tests are done (its workers are no load on the timing tests after)."""
    from ident.fleet.runners import DaskRunner

    with DaskRunner(workers=2) as runner:
        yield runner


@pytest.fixture(scope="package")
def sim_sessions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulated fleet's session folder (with ``fleet_truth.json``)."""
    from daq.config import load_config
    from daq.sim_fleet import FleetSpec, demo_events, write_fleet

    out = tmp_path_factory.mktemp("sessions")
    spec = FleetSpec(robots=ROBOTS, days=DAYS, rate_hz=RATE_HZ,
                     events=demo_events(ROBOTS, DAYS))
    write_fleet(spec, load_config(), out)
    return out


@pytest.fixture(scope="package")
def identified(sim_sessions: Path, cluster, tmp_path_factory: pytest.TempPathFactory):
    """``(fleet folder, FleetRun)`` of the whole simulated fleet, run on the cluster."""
    from ident.fleet.keys import expand
    from ident.fleet.run import run_fleet
    from ident.fleet.settings import FleetSettings

    out = tmp_path_factory.mktemp("fleet") / "FLEET"
    run = run_fleet(expand([sim_sessions]), out, FleetSettings(), cluster)
    return out, run


def copy_sessions(src: Path, dst: Path, n: int) -> list[Path]:
    """The first ``n`` sessions of ``src`` copied to ``dst``."""
    dst.mkdir(parents=True, exist_ok=True)
    out = []
    for p in sorted(src.rglob("*.parquet"))[:n]:
        shutil.copy2(p, dst / p.name)
        out.append(dst / p.name)
    return out
