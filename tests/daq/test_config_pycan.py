"""daq.config and python-can's own configuration: flags > DYNID_* > cell file > python-can
(can.rc, CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE, ~/.canrc), one registry of names."""

from __future__ import annotations

import re
from pathlib import Path

import can
import pytest

from daq.config import DEFAULT_CONFIG, load_config
from daq.errors import ConfigError
from drivers.bus import names, python_can_config

FIXTURE = DEFAULT_CONFIG.parent


@pytest.fixture()
def pycan_clean(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No python-can configuration from this machine: CAN_* unset, HOME a fresh folder."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setattr(can, "rc", {})
    return home


@pytest.fixture()
def bare_bus(tmp_path: Path, pycan_clean: Path) -> Path:
    """The RH06 cell config with a [bus] table that names nothing."""
    (tmp_path / "rh06.urdf").write_text((FIXTURE / "rh06.urdf").read_text())
    (tmp_path / "gsk_150sjtrg.eds").write_text("[FileInfo]\n")
    text = DEFAULT_CONFIG.read_text()
    bus = text[text.index("[bus]"):text.index("[cell]")]
    path = tmp_path / "cell.toml"
    path.write_text(text.replace(bus, "[bus]\n\n"))
    return path


def test_python_can_env_vars_fill_what_the_cell_file_lacks(bare_bus, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "pcan")
    monkeypatch.setenv("CAN_CHANNEL", "PCAN_USBBUS2")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    c = load_config(bare_bus, env={})
    assert (c.bus.interface, c.bus.channel, c.bus.bitrate) == ("pcan", "PCAN_USBBUS2", 500_000)


def test_canrc_file_in_home_applies(bare_bus, pycan_clean) -> None:
    (pycan_clean / ".canrc").write_text("[default]\ninterface = kvaser\nchannel = 0\n")
    c = load_config(bare_bus, env={})
    assert (c.bus.interface, c.bus.channel, c.bus.bitrate) == ("kvaser", "0", 1_000_000)


def test_precedence_flags_then_dynid_env_then_file_then_python_can(bare_bus, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "pcan")
    monkeypatch.setenv("CAN_CHANNEL", "from-python-can")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    # the file names a channel: it beats python-can's; python-can's interface fills the rest
    text = bare_bus.read_text().replace("[bus]\n", '[bus]\nchannel = "from-file"\n')
    bare_bus.write_text(text)
    c = load_config(bare_bus, env={})
    assert (c.bus.interface, c.bus.channel, c.bus.bitrate) == ("pcan", "from-file", 500_000)
    env = {"DYNID_BUS_CHANNEL": "from-env", "DYNID_BUS_INTERFACE": "virtual"}
    c = load_config(bare_bus, env=env)
    assert (c.bus.interface, c.bus.channel) == ("virtual", "from-env")
    c = load_config(bare_bus, env=env, overrides={"bus.channel": "from-flag",
                                                  "bus.bitrate": 800_000})
    assert (c.bus.channel, c.bus.bitrate) == ("from-flag", 800_000)


def test_a_complete_cell_file_never_reads_python_cans_config(tmp_path, pycan_clean,
                                                             monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "no-such-interface")  # would be refused if read
    c = load_config(DEFAULT_CONFIG, env={})
    assert (c.bus.interface, c.bus.channel) == ("virtual", "dynid-cell")


def test_nothing_names_an_interface(bare_bus) -> None:
    with pytest.raises(ConfigError, match=re.escape("key 'bus.interface' is missing")) as e:
        load_config(bare_bus, env={"DYNID_BUS_CHANNEL": "x"})
    assert "python-can" in str(e.value)


def test_python_can_config_naming_an_unknown_interface(bare_bus, monkeypatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "usb")
    with pytest.raises(ConfigError, match=r"bus.interface.*usb"):
        load_config(bare_bus, env={})


def test_python_can_config_file_by_path_and_section(tmp_path, pycan_clean) -> None:
    ini = tmp_path / "can.ini"
    ini.write_text("[default]\ninterface = socketcan\nchannel = can1\n"
                   "[bench]\ninterface = virtual\nchannel = bench\nbitrate = 500000\n")
    assert python_can_config(str(ini))["channel"] == "can1"
    got = python_can_config(str(ini), context="bench")
    assert (got["interface"], got["channel"], got["bitrate"]) == ("virtual", "bench", 500_000)
    empty = python_can_config(str(tmp_path / "none.ini"))
    assert empty["interface"] is None and empty["channel"] is None


@pytest.mark.parametrize("name", ["Virtual", "SLCAN", "gs_usb", "socketcand"])
def test_any_name_of_the_one_registry_is_accepted(bare_bus, name) -> None:
    """Names python-can has that daq.config never listed (gs_usb, socketcand) too."""
    c = load_config(bare_bus, env={}, overrides={"bus.interface": name, "bus.channel": "c"})
    assert c.bus.interface == name.lower() and c.bus.interface in names()


def test_refused_and_unknown_names_in_one_sentence(bare_bus) -> None:
    with pytest.raises(ConfigError, match="refused: it is a multicast") as e:
        load_config(bare_bus, env={}, overrides={"bus.interface": "udp_multicast",
                                                 "bus.channel": "c"})
    assert str(e.value).count(". ") == 0
    with pytest.raises(ConfigError, match=r"choose one of .*pcan.*virtual") as e:
        load_config(bare_bus, env={}, overrides={"bus.interface": "usb", "bus.channel": "c"})
    assert str(e.value).count(". ") == 0
