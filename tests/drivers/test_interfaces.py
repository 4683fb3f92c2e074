import os
import subprocess
import sys
import textwrap

import can
import pytest

from drivers.bus import BACKENDS, backend_class, make_backend, names, open_bus
from drivers.errors import BusError, ConfigurationError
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


def test_unknown_refused_naming_the_valid_choices():
    with pytest.raises(ConfigurationError, match="unknown CAN interface 'nope'") as e:
        open_bus(BusSpec("nope", "x"))
    choices = str(e.value).split("choose one of ", 1)[1].split(", ")
    assert choices == sorted(names())
    assert {"virtual", "slcan", "socketcan", "pcan", "kvaser", "gs_usb"} <= set(choices)
    assert "udp_multicast" not in choices and str(e.value).count(".") <= 1  # one sentence


def test_open_failure_is_bus_error_from_python_can():
    with pytest.raises(BusError) as e:
        open_bus(BusSpec("socketcan", "dynid-no-such-if0"))
    assert e.value.__cause__ is not None


def test_slcan_bad_bitrate_is_configuration_error():
    """python-can's own check (it knows slcan's rates; dynid lists none of them)."""
    with pytest.raises(ConfigurationError, match=r"bad setting.*1000000") as e:
        open_bus(BusSpec("slcan", "loop://", bitrate=123, options={"sleep_after_open": 0}))
    assert isinstance(e.value.__cause__, can.CanInitializationError)


def test_backends_imported_only_when_asked():
    code = textwrap.dedent(
        """
        import sys
        from drivers.bus import open_bus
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
    assert out.stdout.strip() == "can.interfaces.virtual,drivers.bus.virtual"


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

    from drivers.bus.virtual import LeanVirtualBus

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

    from drivers.bus.virtual import LeanVirtualBus

    ch = "lean-stamp"
    with LeanVirtualBus(channel=ch, preserve_timestamps=True) as tx, \
            LeanVirtualBus(channel=ch) as plain_tx, LeanVirtualBus(channel=ch) as rx:
        tx.send(can.Message(timestamp=123.25, arbitration_id=0x181, data=b"\x00"))
        tx.send(can.Message(arbitration_id=0x182, data=b"\x00"))  # unstamped: send time
        plain_tx.send(can.Message(timestamp=123.25, arbitration_id=0x183, data=b"\x00"))
        stamps = {m.arbitration_id: m.timestamp for m in (rx.recv(1.0) for _ in range(3)) if m}
        assert stamps[0x181] == 123.25
        assert stamps[0x182] > 1e9 and stamps[0x183] > 1e9


# ---------------------------------------------------------------- every python-can interface

#: interfaces that open without hardware here, with a channel that needs none
_NO_HARDWARE = {"virtual": "t-every", "slcan": "loop://", "serial": "loop://",
                "robotell": "loop://"}
#: python-can's bus class for an interface name, from its own registry
_PYCAN_CLASS = {name: cls for name, (_, cls) in can.interfaces.BACKENDS.items()}


@pytest.mark.parametrize("name", sorted(can.interfaces.VALID_INTERFACES))
def test_every_python_can_interface_opens_by_name(name):
    """Opened by name through can.Bus; the refused one refused; one needing hardware, a
    vendor library or a daemon fails with BusError/ConfigurationError (no other exception)
    and is skipped saying why."""
    if name in ("udp_multicast", "multicast"):
        with pytest.raises(ConfigurationError, match="is refused: it is a multicast") as e:
            open_bus(BusSpec(name, "239.74.163.2"))
        assert str(e.value).count(". ") == 0
        return
    options = {"sleep_after_open": 0} if name == "slcan" else {}
    channel = _NO_HARDWARE.get(name, "0")
    backend = make_backend(BusSpec(name, channel, options=options))
    try:
        bus = backend.open()
    except (BusError, ConfigurationError) as exc:
        assert name not in _NO_HARDWARE, exc
        assert exc.__cause__ is not None
        pytest.skip(f"{name} needs its hardware, vendor library or daemon here: {exc}")
    try:
        expected = "LeanVirtualBus" if name == "virtual" else _PYCAN_CLASS[name]
        assert type(bus).__name__ == expected
        # loop:// hands every frame written back: received as sent
        peer = open_bus(BusSpec("virtual", channel)) if name == "virtual" else bus
        try:
            bus.send(can.Message(arbitration_id=0x1A5, data=b"\x05\x06", is_extended_id=False))
            got = peer.recv(1.0)
            assert got is not None and got.arbitration_id == 0x1A5
            assert bytes(got.data) == b"\x05\x06"
        finally:
            if peer is not bus:
                peer.shutdown()
    finally:
        backend.shutdown()
        backend.shutdown()
    assert backend.bus is None


def test_an_interface_python_can_has_but_dynid_never_named_opens_through_can_bus():
    """serial (python-can's own serial protocol) has no dynid code at all."""
    cls = backend_class("serial")
    assert cls.__mro__[1].__name__ == "PythonCanBackend"
    assert (cls.name, cls.STAMPS, cls.OWN_ECHO) == ("serial", "host", False)


@pytest.mark.parametrize(("name", "stamps", "echo"), [
    ("socketcan", "host", True), ("pcan", "adapter", True), ("kvaser", "adapter", True),
    ("slcan", "arrival", False), ("virtual", "host", True), ("robotell", "arrival", False),
])
def test_stamp_traits_kept_for_the_cells_answer_filing(name, stamps, echo):
    """What the removed pass-throughs knew (echoes for the SYNC's own stamp) is kept."""
    cls = backend_class(name)
    assert (stamps, echo) == (cls.STAMPS, cls.OWN_ECHO)


def test_a_python_can_plugin_is_an_interface_too(tmp_path):
    """A package registering a bus under python-can's ``can.interface`` entry point."""
    (tmp_path / "dynid_fake_plugin.py").write_text(
        "from can.interfaces.virtual import VirtualBus\n"
        "class FakePluginBus(VirtualBus):\n    pass\n"
    )
    info = tmp_path / "dynid_fake_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: dynid-fake-plugin\n"
                                   "Version: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[can.interface]\ndynid_fake = dynid_fake_plugin:FakePluginBus\n"
    )
    code = textwrap.dedent(
        """
        from drivers.bus import names, open_bus
        from drivers.spec import BusSpec
        assert "dynid_fake" in names()
        bus = open_bus(BusSpec("dynid_fake", "plug"))
        print(type(bus).__name__)
        bus.shutdown()
        """
    )
    root = os.path.dirname(os.path.dirname(os.path.dirname(__file__)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), root])}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=root, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "FakePluginBus"


def test_virtual_bus_internals_the_lean_bus_relies_on_are_still_there():
    """LeanVirtualBus.send uses VirtualBus internals python-can has no public way to; this
    fails loudly (not the cell, quietly) when a python-can release moves them."""
    from can.interfaces.virtual import VirtualBus

    from drivers.bus.virtual import LeanVirtualBus

    assert callable(getattr(VirtualBus, "_check_if_open", None)), "VirtualBus._check_if_open moved"
    with VirtualBus(channel="t-internals", receive_own_messages=True) as plain:
        for attr in ("channel", "queue", "channel_id", "preserve_timestamps",
                     "receive_own_messages"):
            assert hasattr(plain, attr), f"VirtualBus.{attr} moved"
        assert plain.queue in plain.channel and plain.channel_id == "t-internals"
    lean = LeanVirtualBus(channel="t-internals")
    lean.shutdown()
    with pytest.raises(can.CanOperationError):
        lean.send(can.Message(arbitration_id=1))


def test_notifier_reader_threads_the_cell_raises_to_fifo_are_still_where_it_looks():
    """SyncLoop._receive_threads (and bench/daq_bench.py) find python-can's receive
    threads in ``Notifier._readers``: no public way exists; this fails loudly (instead of
    the SYNC loop silently running without SCHED_FIFO receivers) when they move."""
    import threading

    bus = open_bus(BusSpec("virtual", "t-notifier"))
    notifier = can.Notifier(bus, [])
    try:
        readers = getattr(notifier, "_readers", None)
        assert readers is not None, "can.Notifier._readers moved"
        assert [t for t in readers if isinstance(t, threading.Thread)], readers
    finally:
        notifier.stop()
        bus.shutdown()


def test_python_can_backend_hands_spec_and_options_to_can_bus(monkeypatch):
    """What the removed pcan/kvaser/socketcan modules did (channel, bitrate, options such
    as receive_own_messages for the SYNC's echo) now reaches can.Bus; the cell picks BUS
    stamp mode for the echoing ones."""
    from can.interfaces.virtual import VirtualBus

    from drivers.cell.drive_cell import DriveCell
    from drivers.cycle.answers import StampMode

    seen: dict[str, object] = {}

    def fake_bus(**kw):
        seen.update(kw)
        return VirtualBus(channel="t-fake")

    monkeypatch.setattr(can, "Bus", fake_bus)
    spec = BusSpec("PCAN", "PCAN_USBBUS1", 500_000, {"receive_own_messages": True})
    with make_backend(spec) as bus:
        assert isinstance(bus, can.BusABC)
    assert seen == {"interface": "pcan", "channel": "PCAN_USBBUS1", "bitrate": 500_000,
                    "receive_own_messages": True}
    assert DriveCell._mode_of(BusSpec("pcan", "x")) == StampMode.BUS
    assert DriveCell._mode_of(BusSpec("socketcan", "x")) == StampMode.BUS
    assert DriveCell._mode_of(BusSpec("slcan", "x")) == StampMode.ARRIVAL
    assert DriveCell._mode_of(BusSpec("gs_usb", "x")) == StampMode.HOST
