"""Torque truth: a joint whose rated current / torque is unknown (missing, or 0 as an EDS
default reads) in both the drive and the configuration is refused before anything moves,
and the session carries where every value of the torque chain came from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cycle.guard import SetpointGuard
from drivers.errors import ConfigurationError
from drivers.spec import BusSpec

from .conftest import GSK_EDS, joint
from .test_cell import RATE, N, Sniffer

sim_cell = pytest.importorskip("drivers.sim.cell")


@pytest.fixture
def fast_timeouts(monkeypatch):
    monkeypatch.setattr(DriveCell, "HEARTBEAT_TIMEOUT_S", 0.3)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)


def _eds_reading_zero(tmp_path: Path, index: str) -> Path:
    """The project EDS with object ``index`` (``"6075"`` / ``"6076"``) defaulting to 0."""
    text = GSK_EDS.read_text()
    head, sep, rest = text.partition(f"[{index}]\n")
    body, blank, tail = rest.partition("\n\n")
    lines = ["DefaultValue=0" if ln.startswith("DefaultValue=") else ln
             for ln in body.split("\n")]
    out = tmp_path / f"zero_{index}.eds"
    out.write_text(head + sep + "\n".join(lines) + blank + tail)
    return out


@pytest.mark.parametrize(
    ("index", "source", "unset"),
    [("6076", "torque", "rated_torque_nm"), ("6075", "current", "rated_current_a")],
)
def test_rated_value_reading_zero_is_refused_before_any_rpdo(
        channel, fast_timeouts, tmp_path, index, source, unset) -> None:
    eds = _eds_reading_zero(tmp_path, index)
    specs = [joint(i, torque_source=source, **({unset: None} if i == 3 else {}))
             for i in range(1, N + 1)]
    bus = BusSpec("virtual", channel)
    guard = SetpointGuard(-np.full(N, 3.0), np.full(N, 3.0), np.full(N, 2.0),
                          np.full(N, 20.0), 1.0 / RATE)
    with sim_cell.SimCell(bus, specs, eds) as sim:
        sniffer = Sniffer(channel)
        try:
            with DriveCell(bus, specs, eds, guard=guard) as cell:
                with pytest.raises(ConfigurationError, match=r"drive 3.*rated") as err:
                    cell.start(RATE)
                assert "neither" in str(err.value)
            sniffer.settle()
            rpdos = [i for i, _ in sniffer.frames if 0x201 <= i <= 0x27F]
            assert rpdos == []  # not one RPDO: nothing was commanded
            assert sniffer.count(0x80) == 0  # and no SYNC
            assert all(d.state.name != "OPERATION_ENABLED" for d in sim.drives)
        finally:
            sniffer.close()


def test_torque_chain_says_where_each_value_came_from(channel, fast_timeouts) -> None:
    specs = [joint(i, **({"rated_current_a": None} if i == 2 else {}))
             for i in range(1, N + 1)]
    bus = BusSpec("virtual", channel)
    guard = SetpointGuard(-np.full(N, 3.0), np.full(N, 3.0), np.full(N, 2.0),
                          np.full(N, 20.0), 1.0 / RATE)
    with sim_cell.SimCell(bus, specs, GSK_EDS), DriveCell(bus, specs, GSK_EDS,
                                                          guard=guard) as cell:
        cell.start(RATE)
        chains = cell.torque_chains()
    assert chains[0]["torque_source"] == "current"
    assert chains[0]["values_from"]["rated_current_a"] == "config"
    assert chains[1]["rated_current_a"] == pytest.approx(7.5)  # the EDS's 7500 mA
    assert chains[1]["values_from"]["rated_current_a"] == {"drive": "0x6075"}
    assert chains[1]["kt_nm_per_a"] == pytest.approx(1.33)
    assert chains[1]["values_from"]["kt_nm_per_a"] == "config"
    assert {"gear_ratio", "efficiency"} <= set(chains[1])
