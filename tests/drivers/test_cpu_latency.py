"""cpu_latency_us: a PM QoS CPU latency request held while the SYNC loop runs, refused in one
sentence where it is not permitted (the device is replaced by a file: no test changes the
machine's idle states)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from drivers.cell.drive_cell import DriveCell
from drivers.cycle.loop import SyncLoop
from drivers.errors import ConfigurationError
from drivers.realtime import cpu_latency
from drivers.spec import BusSpec

from .conftest import GSK_EDS
from .test_cell import RATE, guard, joints, wave

sim_cell = pytest.importorskip("drivers.sim.cell")


@pytest.fixture
def device(tmp_path, monkeypatch) -> Path:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(struct.pack("=i", 2_000_000_000))  # the kernel's "no constraint"
    monkeypatch.setattr(cpu_latency, "DEVICE", dev)
    return dev


def open_on(dev: Path) -> int:
    """How many of this process's file descriptors are open on ``dev``."""
    fds = Path("/proc/self/fd")
    if not fds.is_dir():
        pytest.skip("no /proc/self/fd")
    return sum(1 for fd in fds.iterdir() if os.path.realpath(fd) == str(dev.resolve()))


def test_request_is_written_and_held_for_the_body_only(device):
    with cpu_latency.cpu_latency(0):
        assert struct.unpack("=i", device.read_bytes()[:4]) == (0,)
        assert open_on(device) == 1  # the kernel keeps the request while the file is open
    assert open_on(device) == 0


def test_request_ends_also_when_the_body_raises(device):
    with pytest.raises(KeyError), cpu_latency.cpu_latency(50):
        assert struct.unpack("=i", device.read_bytes()[:4]) == (50,)
        raise KeyError("boom")
    assert open_on(device) == 0


def test_none_touches_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(cpu_latency, "DEVICE", tmp_path / "absent")
    cpu_latency.check_permitted(None)
    with cpu_latency.cpu_latency(None):
        pass
    assert not (tmp_path / "absent").exists()


def test_not_permitted_is_one_sentence(device, monkeypatch):
    def refuse(path, flags, *a):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "open", refuse)
    with pytest.raises(ConfigurationError,
                       match=r"CPU latency request .* not permitted .* udev rule.* "
                             r"cell\.cpu_latency_us unset"):
        cpu_latency.check_permitted(0)


def test_missing_device_and_negative_value_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(cpu_latency, "DEVICE", tmp_path / "absent")
    with pytest.raises(ConfigurationError, match="cannot request a CPU latency of 0 us"):
        cpu_latency.check_permitted(0)
    with pytest.raises(ConfigurationError, match="must be 0 or more"):
        cpu_latency.check_permitted(-1)


def test_start_refuses_before_enabling(channel, tmp_path, monkeypatch):
    monkeypatch.setattr(cpu_latency, "DEVICE", tmp_path / "absent")
    monkeypatch.setattr(SyncLoop, "CPU_LATENCY_US", 0)
    bus = BusSpec("virtual", channel)
    with sim_cell.SimCell(bus, joints(), GSK_EDS) as sim, \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        with pytest.raises(ConfigurationError, match="cannot request a CPU latency"):
            cell.start(RATE)
        assert all(d.state.name != "OPERATION_ENABLED" for d in sim.drives)


def test_run_holds_the_request_while_cycles_go_out(channel, device, monkeypatch):
    monkeypatch.setattr(SyncLoop, "CPU_LATENCY_US", 0)
    bus = BusSpec("virtual", channel)
    held: list[int] = []
    with sim_cell.SimCell(bus, joints(), GSK_EDS), \
            DriveCell(bus, joints(), GSK_EDS, guard=guard()) as cell:
        cell.start(RATE)
        assert open_on(device) == 0
        cell.run(wave, 5, lambda s: held.append(open_on(device)), RATE)
        assert open_on(device) == 0
    assert held == [1] * 5
