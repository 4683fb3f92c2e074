import os
import subprocess
import sys
import textwrap

import can
import pytest

from drivers.errors import BusError, ConfigurationError
from drivers.interfaces import BACKENDS, make_backend, open_bus
from drivers.spec import BusSpec
from ident.errors import InputError


def test_virtual_by_name_carries_frames():
    a = open_bus(BusSpec("virtual", "t-iface"))
    b = open_bus(BusSpec("Virtual", "t-iface"))
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == 0x123 and bytes(msg.data) == b"\x01\x02"
    finally:
        a.shutdown()
        b.shutdown()


def test_backend_is_context_manager_with_idempotent_shutdown():
    backend = make_backend(BusSpec("virtual", "t-ctx"))
    with backend as bus:
        assert isinstance(bus, can.BusABC)
    backend.shutdown()
    backend.shutdown()
    assert backend.bus is None


@pytest.mark.parametrize("name", ["udp_multicast", "multicast", "UDP_MULTICAST"])
def test_multicast_refused(name):
    with pytest.raises(ConfigurationError, match="refused") as e:
        open_bus(BusSpec(name, "239.0.0.1"))
    assert isinstance(e.value, InputError)


def test_unknown_refused():
    with pytest.raises(ConfigurationError, match="unknown CAN interface 'nope'"):
        open_bus(BusSpec("nope", "x"))


def test_open_failure_is_bus_error_from_python_can():
    with pytest.raises(BusError) as e:
        open_bus(BusSpec("socketcan", "dynid-no-such-if0"))
    assert e.value.__cause__ is not None


def test_slcan_bad_bitrate_is_configuration_error():
    with pytest.raises(ConfigurationError):
        open_bus(BusSpec("slcan", "loop://", bitrate=123, options={"sleep_after_open": 0}))


def test_backends_imported_only_when_asked():
    code = textwrap.dedent(
        """
        import sys
        from drivers.interfaces import open_bus
        from drivers.spec import BusSpec
        mods = %r
        assert not [m for m in mods if m in sys.modules], 'imported too early'
        bus = open_bus(BusSpec('virtual', 'x'))
        bus.shutdown()
        loaded = sorted(m for m in mods if m in sys.modules)
        print(','.join(loaded))
        """
    ) % (
        [m for m, _ in BACKENDS.values()]
        + ["can.interfaces.pcan", "can.interfaces.kvaser", "can.interfaces.slcan",
           "can.interfaces.socketcan", "can.interfaces.virtual"]
    )
    env = dict(os.environ)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))),
                         check=True)
    assert out.stdout.strip() == "can.interfaces.virtual,drivers.interfaces.virtual"


@pytest.mark.vcan
def test_vcan0_when_present():
    if not os.path.exists("/sys/class/net/vcan0"):
        pytest.skip("no vcan0 interface here")
    a = open_bus(BusSpec("socketcan", "vcan0"))
    b = open_bus(BusSpec("socketcan", "vcan0"))
    try:
        a.send(can.Message(arbitration_id=0x321, data=b"\x07", is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == 0x321
    finally:
        a.shutdown()
        b.shutdown()


def test_lean_virtual_bus_gives_each_receiver_its_own_copy_and_talks_to_plain_virtual() -> None:
    import time

    import can
    from can.interfaces.virtual import VirtualBus

    from drivers.interfaces.virtual import LeanVirtualBus

    ch = "lean-copy"
    with LeanVirtualBus(channel=ch) as tx, LeanVirtualBus(channel=ch) as a, \
            VirtualBus(channel=ch) as b:
        sent = can.Message(arbitration_id=0x181, data=b"\x01\x02\x03", is_extended_id=False)
        t0 = time.time()
        tx.send(sent)
        ra, rb = a.recv(1.0), b.recv(1.0)
        assert ra is not None and rb is not None and tx.recv(0.0) is None  # no own echo
        for r in (ra, rb):
            assert r.arbitration_id == 0x181 and bytes(r.data) == b"\x01\x02\x03"
            assert r.is_rx and r.channel == ch and r.dlc == 3 and not r.is_extended_id
            assert t0 <= r.timestamp <= time.time()
        ra.data[0] = 0xFF
        assert rb.data[0] == 0x01 and sent.data[0] == 0x01  # independent copies
        b.send(can.Message(arbitration_id=0x701, data=b"\x05"))  # plain -> lean
        got = a.recv(1.0)
        assert got is not None and got.arbitration_id == 0x701


def test_lean_virtual_bus_keeps_a_senders_stamp_only_when_asked_and_given() -> None:
    import can

    from drivers.interfaces.virtual import LeanVirtualBus

    ch = "lean-stamp"
    with LeanVirtualBus(channel=ch, preserve_timestamps=True) as tx, \
            LeanVirtualBus(channel=ch) as plain_tx, LeanVirtualBus(channel=ch) as rx:
        tx.send(can.Message(timestamp=123.25, arbitration_id=0x181, data=b"\x00"))
        tx.send(can.Message(arbitration_id=0x182, data=b"\x00"))  # unstamped: send time
        plain_tx.send(can.Message(timestamp=123.25, arbitration_id=0x183, data=b"\x00"))
        stamps = {m.arbitration_id: m.timestamp for m in (rx.recv(1.0) for _ in range(3)) if m}
        assert stamps[0x181] == 123.25
        assert stamps[0x182] > 1e9 and stamps[0x183] > 1e9
