"""LSS (CiA 305) against simulated drives whose EDS declares it (the EPOS4-like one)."""

from __future__ import annotations

import pytest

from drivers.drive.lss import LssIdentity, configure, inquire
from drivers.errors import DriveError
from drivers.spec import BusSpec

from .conftest import GSK_EDS, joint
from .vendor_dicts import epos4_like, export

sim_cell = pytest.importorskip("drivers.sim.cell")


def test_inquire_a_single_fresh_drive(channel, tmp_path):
    bus = BusSpec("virtual", channel)
    eds = export(epos4_like(5), tmp_path / "e.eds")
    with sim_cell.SimCell(bus, [joint(5, eds=eds)], eds):
        ident = inquire(bus)
    assert ident == LssIdentity(0xFB, 0x65000000, 0x01000000, 5, node_id=5)


def test_configure_by_identity_among_several(channel, tmp_path):
    bus = BusSpec("virtual", channel)
    js = [joint(i, eds=export(epos4_like(i), tmp_path / f"e{i}.eds")) for i in (1, 2, 3)]
    with sim_cell.SimCell(bus, js, js[0].eds) as sim:
        configure(bus, LssIdentity(0xFB, 0x65000000, 0x01000000, 2), 9, bitrate=500_000)
        lss = {d.node_id: d.lss for d in sim.drives}
        assert lss[2] is not None and (lss[2].stored_node_id, lss[2].stored_bitrate) == (
            9, 500_000)
        assert all(lss[i] is not None and lss[i].stored_node_id == i for i in (1, 3))
        assert not any(x.configuration for x in lss.values() if x is not None)  # back to waiting
        with pytest.raises(DriveError, match="no drive with vendor 0x000000FB"):
            configure(bus, LssIdentity(0xFB, 0x65000000, 0x01000000, 77), 9)


def test_a_drive_without_lss_does_not_answer(channel):
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, [joint(1)], GSK_EDS) as sim:  # LSS_Supported=0
        assert sim.drives[0].lss is None
        with pytest.raises(DriveError, match=r"no LSS slave answered .* 1000000 bit/s"):
            inquire(bus, timeout_s=0.1)
