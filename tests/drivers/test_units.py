"""Units through the drive's factor group (0x608F/0x6091/0x6092) and the following error
window and time (0x6065/0x6066) written in the drive's units."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.errors import ConfigurationError
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints

sim_cell = pytest.importorskip("drivers.sim.cell")


def _record(index: int, name: str, num: int, den: int, access: str = "rw") -> str:
    head = f"[{index:04X}]\nParameterName={name}\nObjectType=0x9\nSubNumber=0x3\n\n"
    sub0 = (f"[{index:04X}sub0]\nParameterName=Highest sub-index supported\nObjectType=0x7\n"
            "DataType=0x0005\nAccessType=const\nDefaultValue=2\nPDOMapping=0\n\n")
    subs = "".join(
        f"[{index:04X}sub{s}]\nParameterName={name} {s}\nObjectType=0x7\nDataType=0x0007\n"
        f"AccessType={access}\nDefaultValue={v}\nPDOMapping=0\n\n"
        for s, v in ((1, num), (2, den)))
    return head + sub0 + subs


def eds_with(tmp_path: Path, *records: str) -> Path:
    path = tmp_path / "factor.eds"
    path.write_text(GSK_EDS.read_text() + "\n" + "".join(records))
    return path


@pytest.fixture
def env(channel, monkeypatch):
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)
    bus = BusSpec("virtual", channel)
    made = []

    def make(eds):
        sim = sim_cell.SimCell(bus, joints(), eds)
        cell = DriveCell(bus, joints(), eds, guard=guard())
        made.append((cell, sim))
        return cell, sim

    yield make
    for cell, sim in made:
        cell.shutdown()
        sim.shutdown()


def test_matching_encoder_resolution_and_window_in_increments(env, tmp_path):
    cell, sim = env(eds_with(tmp_path, _record(0x608F, "Position encoder resolution", 131072, 1)))
    cell.start(RATE)
    j = joints()[0]
    counts_per_rad = j.counts_per_rev * j.gear_ratio / (2 * math.pi)
    d = sim.drive(1)
    assert d._read(0x6065, 0) == math.ceil(j.following_error_rad * counts_per_rad)
    assert d._read(0x6066, 0) == math.ceil(2 * 1000 / RATE)  # two cycles, ms


def test_encoder_resolution_other_than_the_config_refused(env, tmp_path):
    cell, _ = env(eds_with(tmp_path, _record(0x608F, "Position encoder resolution", 4096, 1)))
    with pytest.raises(ConfigurationError, match=r"4096 encoder increments .*0x608F = 4096/1.*"
                                                 r"counts_per_rev = 131072"):
        cell.start(RATE)


def test_read_only_factor_group_that_is_not_increments_refused(env, tmp_path):
    eds = eds_with(tmp_path, _record(0x608F, "Position encoder resolution", 131072, 1),
                   _record(0x6091, "Gear ratio", 10, 1, "ro"),
                   _record(0x6092, "Feed constant", 360, 1, "ro"))
    cell, sim = env(eds)
    with pytest.raises(ConfigurationError) as e:
        cell.start(RATE)
    text = str(e.value)
    assert "position units of 3640.89 encoder increments" in text
    assert "set 0x6091 and 0x6092 to 1/1" in text and "gear ratio 10 also differs" in text
    assert all(d.state.name == "SWITCH_ON_DISABLED" for d in sim.drives)


def test_writable_feed_constant_set_so_a_unit_is_an_increment(env, tmp_path):
    eds = eds_with(tmp_path, _record(0x608F, "Position encoder resolution", 131072, 1),
                   _record(0x6092, "Feed constant", 1, 1))
    cell, sim = env(eds)
    cell.start(RATE)
    assert (sim.drive(3)._read(0x6092, 1), sim.drive(3)._read(0x6092, 2)) == (131072, 1)
    notes = [w for w in cell.warnings if w["kind"] == "units"]
    assert len(notes) == len(joints()) and "0x6092" in str(notes[0]["text"])
