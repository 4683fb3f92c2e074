"""A simulated drive never makes up its identity (0x1000, 0x1018 sub 1..3)."""

from __future__ import annotations

import math

import canopen
import pytest

from drivers.sim.errors import ConfigurationError
from drivers.sim.od import seed_values
from tests.sim.conftest import joint
from tests.sim.helpers import EDS


def _od(tmp_path, text: str) -> canopen.ObjectDictionary:
    path = tmp_path / "x.eds"
    path.write_text(text)
    return canopen.import_od(str(path), 3)


def _seeds(od):
    spec = joint(3)
    return seed_values(od, spec, 3, spec.gear_ratio * spec.counts_per_rev / (2 * math.pi))


def test_device_type_without_default_refused(tmp_path):
    text = EDS.read_text().replace("DefaultValue=0x00020192\n", "", 1)
    with pytest.raises(ConfigurationError, match=r"0x1000:0 \(Device type\) no default"):
        _seeds(_od(tmp_path, text))


def test_identity_from_device_info_not_from_placeholders(tmp_path):
    text = EDS.read_text().replace("DefaultValue=0x00000D1D\n", "DefaultValue=0\n", 1)
    seeds = _seeds(_od(tmp_path, text))
    assert int.from_bytes(seeds[(0x1018, 1)], "little") == 0xD1D  # from [DeviceInfo]
    assert int.from_bytes(seeds[(0x1018, 2)], "little") == 0x150100


def test_identity_without_default_or_device_info_refused(tmp_path):
    text = EDS.read_text().replace("ProductNumber=0x00150100\n", "").replace(
        "DefaultValue=0x00150100\n", "", 1)
    with pytest.raises(ConfigurationError, match=r"0x1018:2 .* no default"):
        _seeds(_od(tmp_path, text))
