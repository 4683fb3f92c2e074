"""The project's EDS and the third-party ones, as a simulated drive sees them."""

from __future__ import annotations

import canopen
import pytest
from canopen.objectdictionary import ODVariable

from drivers.sim.drive import SimDrive, load_od
from drivers.sim.errors import ConfigurationError
from tests.sim.conftest import joint
from tests.sim.helpers import EDS, THIRD_PARTY, channel_name

REQUIRED = [
    0x1000, 0x1001, 0x1005, 0x1006, 0x1008, 0x1017, 0x1018,
    *range(0x1400, 0x1404), *range(0x1600, 0x1604), *range(0x1800, 0x1804), *range(0x1A00, 0x1A04),
    0x603F, 0x6040, 0x6041, 0x605A, 0x6060, 0x6061, 0x6064, 0x6065, 0x606C, 0x6071, 0x6072,
    0x6075, 0x6076, 0x6077, 0x6078, 0x607A, 0x60B2, 0x60C2, 0x6502,
]  # fmt: skip


def test_project_eds_loads_with_every_required_object() -> None:
    od = canopen.import_od(str(EDS), 3)
    missing = [hex(i) for i in REQUIRED if i not in od]
    assert missing == []
    assert od[0x1000].default & 0xFFFF == 402  # CiA 402 device
    assert od[0x1008].default.startswith("GSK 150SJTRG")
    assert od[0x6502].default & (1 << 7)  # CSP supported


def test_project_eds_pdo_defaults_and_writable_mapping() -> None:
    od = canopen.import_od(str(EDS), 3)
    tpdo1 = [od[0x1A00][s].default for s in range(1, od[0x1A00][0].default + 1)]
    assert tpdo1 == [0x60640020, 0x60780010, 0x60410010]
    assert od[0x1800][1].default == 0x183 and od[0x1800][2].default == 1
    rpdo1 = [od[0x1600][s].default for s in range(1, od[0x1600][0].default + 1)]
    assert rpdo1 == [0x607A0020, 0x60400010]
    assert od[0x1400][1].default == 0x203
    assert od[0x1801][1].default & (1 << 31)  # the others start invalid
    for base in (0x1600, 0x1A00):
        for k in range(4):
            rec = od[base + k]
            assert all(rec[s].writable for s in rec.subindices)
    for index in (0x6041, 0x6064, 0x6078, 0x6077, 0x606C, 0x607A, 0x6040):
        assert od[index].pdo_mappable
    assert od[0x6078].data_type == 0x3 and od[0x6077].data_type == 0x3  # INTEGER16
    assert od[0x6075].data_type == 0x7 and od[0x6076].data_type == 0x7  # UNSIGNED32


@pytest.mark.parametrize("eds", [EDS, *THIRD_PARTY], ids=lambda p: p.name)
def test_every_eds_loads_into_a_sim_drive_and_every_entry_is_readable(eds) -> None:
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(interface="virtual", channel=channel_name())
    try:
        with SimDrive(net, 5, eds, joint(5)) as drive:
            _check_readable(drive)
        drive.shutdown()  # idempotent
    finally:
        net.disconnect()


def _check_readable(drive: SimDrive) -> None:
    unreadable = []
    for index in drive.od:
        obj = drive.od[index]
        subs = [obj] if isinstance(obj, ODVariable) else list(obj.values())
        for var in subs:
            if not var.readable:
                continue
            try:
                drive.node.get_data(var.index, var.subindex, check_readable=True)
            except canopen.SdoAbortedError:
                unreadable.append(f"0x{var.index:04X}:{var.subindex}")
    assert unreadable == []
    assert drive.has_current == (0x6078 in drive.od)


def test_ros2_eds_has_no_current_object_so_the_drive_reports_position_only() -> None:
    ros2 = [p for p in THIRD_PARTY if "ros2" in p.name]
    if not ros2:
        pytest.skip("third-party EDS not present")
    od = load_od(ros2[0], 2)
    assert 0x6078 not in od and 0x6077 not in od


def test_broken_eds_is_a_configuration_error_naming_the_file(tmp_path) -> None:
    bad = tmp_path / "bad.eds"
    bad.write_text("[1000]\nParameterName=x\nObjectType=0x7\n")
    with pytest.raises(ConfigurationError, match=r"bad\.eds"):
        load_od(bad, 1)
    no402 = tmp_path / "no402.eds"
    text = EDS.read_text().replace("[6041]", "[2041]").replace("=0x6041", "=0x2041")
    no402.write_text(text)
    with pytest.raises(ConfigurationError, match="0x6041"):
        load_od(no402, 1)
