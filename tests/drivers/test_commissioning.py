"""Commissioning from files: identity checked before enabling, DCF values downloaded in
order (0x1019 before 0x1006, PDO objects left to the layout), and `daq bus scan`."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cell.scan import scan
from drivers.drive.commissioning import download_plan, format_plan, read_dcf
from drivers.errors import IdentityMismatch
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, N, guard, joints

sim_cell = pytest.importorskip("drivers.sim.cell")


def make_dcf(path: Path, values: dict[str, str], eds: Path = GSK_EDS) -> Path:
    """The EDS with ``ParameterValue`` added to the named sections (e.g. ``"6072"``)."""
    out = []
    for line in eds.read_text().splitlines():
        out.append(line)
        name = line.strip()[1:-1] if line.startswith("[") else None
        if name in values:
            out.append(f"ParameterValue={values[name]}")
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setattr(DriveCell, "SDO_TIMEOUT_S", 0.5)
    monkeypatch.setattr(DriveCell, "BOOT_TIMEOUT_S", 1.0)


def test_read_dcf_in_file_order_with_nodeid(tmp_path):
    dcf = make_dcf(tmp_path / "d.dcf", {"1018sub2": "0x00150100", "1400sub1": "$NODEID+0x200",
                                        "6072": "2500", "1006": "5000"})
    values = read_dcf(dcf, 3)
    assert [(v.index, v.subindex) for v in values] == [(0x1006, 0), (0x1018, 2), (0x1400, 1),
                                                       (0x6072, 0)]
    assert values[2].value == 0x203 and values[3].value == 2500
    assert not values[1].writable and values[0].writable


def test_plan_puts_0x1019_before_0x1006_and_leaves_pdos_to_the_layout(tmp_path):
    eds = tmp_path / "with1019.eds"
    eds.write_text(GSK_EDS.read_text() + "\n[1019]\nParameterName=Synchronous counter overflow"
                   "\nObjectType=0x7\nDataType=0x0005\nAccessType=rw\nDefaultValue=0\n")
    dcf = make_dcf(tmp_path / "d.dcf", {"1006": "5000", "1019": "10", "1400sub1": "0x201",
                                        "6072": "2500", "1018sub1": "0xD1D"}, eds)
    steps = download_plan(read_dcf(dcf, 1))
    written = [(s.item.index, s.value) for s in steps if s.value is not None]
    assert written == [(0x1019, 10), (0x1006, 5000), (0x6072, 2500)]
    notes = {s.item.index: s.note for s in steps}
    assert "layout" in notes[0x1400] and "checked" in notes[0x1018] and "CiA 301" in notes[0x1019]
    listing = format_plan(1, dcf, steps)
    assert listing[0].startswith("drive 1: 5 values") and len(listing) == 6


def test_dcf_values_reach_the_simulated_drive(channel, fast, tmp_path):
    dcf = make_dcf(tmp_path / "j.dcf", {"6072": "2500", "60B2": "7", "1018sub2": "0x00150100"})
    js = [dataclasses.replace(j, dcf=dcf) if j.node_id in (2, 5) else j for j in joints()]
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, js, GSK_EDS) as sim, \
            DriveCell(bus, js, GSK_EDS, guard=guard()) as cell:
        cell.start(RATE)
        for d in sim.drives:
            commissioned = d.node_id in (2, 5)
            assert d._read(0x6072, 0) == (2500 if commissioned else 3000)
            assert d._read(0x60B2, 0) == (7 if commissioned else 0)


def _assert_nothing_enabled(sim) -> None:
    assert all(d.state.name == "SWITCH_ON_DISABLED" for d in sim.drives)


def test_dcf_identity_mismatch_refused_before_anything_is_written(channel, fast, tmp_path):
    dcf = make_dcf(tmp_path / "j.dcf", {"6072": "2500", "1018sub2": "0x00000999"})
    js = [dataclasses.replace(j, dcf=dcf) if j.node_id == 4 else j for j in joints()]
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, js, GSK_EDS) as sim, \
            DriveCell(bus, js, GSK_EDS, guard=guard()) as cell:
        with pytest.raises(IdentityMismatch) as e:
            cell.start(RATE)
        assert "drive 4" in str(e.value) and "product code 0x00150100" in str(e.value)
        assert "its DCF expects 0x00000999" in str(e.value)
        _assert_nothing_enabled(sim)
        assert sim.drive(4)._read(0x6072, 0) == 3000


def test_config_identity_mismatch_refused(channel, fast):
    js = [dataclasses.replace(j, serial_number=1234) if j.node_id == 6 else j for j in joints()]
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, js, GSK_EDS) as sim, \
            DriveCell(bus, js, GSK_EDS, guard=guard()) as cell:
        with pytest.raises(IdentityMismatch, match="serial number 0x00000000, the "
                                                   "configuration expects 0x000004D2"):
            cell.start(RATE)
        _assert_nothing_enabled(sim)


def test_wrong_eds_refused_by_its_vendor(channel, fast, tmp_path):
    other = tmp_path / "other.eds"
    other.write_text(GSK_EDS.read_text().replace("VendorNumber=0x00000D1D",
                                                 "VendorNumber=0x000000FB"))
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS), \
            DriveCell(bus, joints(), other, guard=guard()) as cell, \
            pytest.raises(IdentityMismatch, match="vendor id 0x00000D1D, its EDS expects"):
        cell.start(RATE)


# ---------------------------------------------------------------------- scan
def test_scan_lists_six_nodes_with_identity(channel):
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS) as sim:
        sim.drive(2).heartbeat.set_period(0.05)  # one node with its heartbeat on
        report = scan(bus, joints(), lambda j: GSK_EDS)
    assert [n.node_id for n in report.nodes] == list(range(1, N + 1))
    assert report.ok and all(n.answered for n in report.nodes)
    for n in report.nodes:
        assert n.device_type == 0x00020192
        assert n.identity == {1: 0xD1D, 2: 0x150100, 3: 0x10000, 4: 0}
    assert report.nodes[1].nmt_state == "PRE-OPERATIONAL" and report.nodes[0].nmt_state is None


def test_scan_flags_a_node_whose_identity_differs_a_stranger_and_a_silent_one(channel):
    bus = BusSpec("virtual", channel)
    present = joints()  # nodes 1..6 on the bus
    wanted = [dataclasses.replace(j, product_code=0x999) if j.node_id == 3 else j
              for j in present[:5]]
    wanted.append(dataclasses.replace(present[0], name="joint7", node_id=7))
    with sim_cell.SimCell(bus, present, GSK_EDS):
        report = scan(bus, wanted, lambda j: GSK_EDS)
    assert not report.ok
    by_id = {n.node_id: n for n in report.nodes}
    assert set(by_id) == {1, 2, 3, 4, 5, 6, 7}
    assert by_id[3].differences == (
        "product code 0x00150100, the configuration expects 0x00000999",)
    assert by_id[6].joint is None and by_id[6].differences == ("not in the configuration",)
    assert not by_id[7].answered and "did not answer" in by_id[7].differences[0]
    assert all(by_id[i].ok for i in (1, 2, 4, 5))
