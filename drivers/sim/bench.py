"""Speed of the simulated cell, printed (CLI): ``python -m drivers.sim.bench [--rate HZ]``.

1. ``per-SYNC``: the cell's work for one SYNC (6 drives, RobotPhysics of the RH06,
   6 TPDOs packed and sent), called directly, no bus latency.
2. ``bus``: a raw python-can master on the virtual bus sends 6 RPDOs + SYNC per cycle
   at ``--rate`` for ``--seconds`` and counts cycles whose 6 TPDOs did not all arrive
   before the next cycle was due.

3. ``slcan``: python-can's slcan client through :class:`SlcanBridge` to the virtual
   bus: round trip of one cycle (6 RPDOs + SYNC out, 6 TPDOs of an echoing peer back).

Figures depend on the machine and its load; nothing here is asserted.
"""

from __future__ import annotations

import argparse
import struct
import time
import tomllib
import uuid

import can
import numpy as np

from drivers.sim.cell import SimCell
from drivers.sim.drive import NMT_OPERATIONAL
from drivers.sim.physics import RobotPhysics
from drivers.sim.statemachine import CSP, DriveState
from drivers.sim.truth import TrueParameters, build_model
from drivers.spec import BusSpec, JointSpec
from dynid_fixtures import cell_dir

FIXTURE = cell_dir()
_KEYS = ("name", "node_id", "gear_ratio", "kt_nm_per_a", "counts_per_rev", "efficiency",
         "direction", "offset_counts", "rated_torque_nm", "rated_current_a")  # fmt: skip


def _rh06() -> tuple[list[JointSpec], RobotPhysics]:
    cfg = tomllib.loads((FIXTURE / "cell.toml").read_text(encoding="utf-8"))
    specs = [JointSpec(**{k: j[k] for k in _KEYS}) for j in cfg["joints"]]
    names = [s.name for s in specs]
    urdf = FIXTURE / "rh06.urdf"
    model, _ = build_model(urdf, names)
    true = TrueParameters.from_toml(FIXTURE / "true_params.toml", model, names)
    return specs, RobotPhysics(urdf, names, true)


def bench_per_sync(n_cycles: int) -> float:
    """Mean seconds of cell work per SYNC."""
    specs, physics = _rh06()
    with SimCell(BusSpec("virtual", f"bench-{uuid.uuid4().hex[:8]}"), specs,
                 FIXTURE / "gsk_150sjtrg.eds", physics=physics) as cell:  # fmt: skip
        for d in cell.drives:  # as if a master had enabled them in CSP
            d.node.nmt._state = NMT_OPERATIONAL
            d._mode, d._state = CSP, DriveState.OPERATION_ENABLED
            d.on_sync()
        t0 = time.perf_counter()
        for k in range(n_cycles):
            for d in cell.drives:
                d._target_counts = d.counts_from_q(0.3 * np.sin(0.004 * k))
            cell._on_sync(0x80, bytearray(), 0.002 * k)
        return (time.perf_counter() - t0) / n_cycles


def _sdo_write(bus: can.BusABC, node: int, index: int, value: int, size: int) -> None:
    cmd = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    data = struct.pack("<BHB", cmd, index, 0) + value.to_bytes(size, "little", signed=True)
    bus.send(can.Message(arbitration_id=0x600 + node, is_extended_id=False,
                         data=data.ljust(8, b"\0")))  # fmt: skip
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        r = bus.recv(0.1)
        if r is not None and r.arbitration_id == 0x580 + node:
            return
    raise TimeoutError(f"node {node} did not answer the SDO write of 0x{index:04X}")


def bench_bus(rate_hz: float, seconds: float) -> tuple[int, int, float, float]:
    """``(cycles, late cycles, wall s, process CPU s)`` of a raw master at ``rate_hz``."""
    specs, physics = _rh06()
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    eds = FIXTURE / "gsk_150sjtrg.eds"
    with (
        SimCell(BusSpec("virtual", channel), specs, eds, physics=physics) as cell,
        can.Bus(interface="virtual", channel=channel) as bus,
    ):
        for s in specs:
            _sdo_write(bus, s.node_id, 0x6060, CSP, 1)
            _sdo_write(bus, s.node_id, 0x1006, round(1e6 / rate_hz), 4)
            for cw in (0x06, 0x07, 0x0F):
                _sdo_write(bus, s.node_id, 0x6040, cw, 2)
            bus.send(can.Message(arbitration_id=0, is_extended_id=False,
                                 data=bytes([1, s.node_id])))  # fmt: skip
        tpdo_ids = {0x180 + s.node_id for s in specs}
        n = round(rate_hz * seconds)
        late = 0
        c0, t0 = time.process_time(), time.perf_counter()
        for k in range(n):
            due = t0 + (k + 1) / rate_hz
            for s in specs:
                counts = cell.drive(s.node_id).counts_from_q(0.2 * np.sin(np.pi * k / rate_hz))
                data = struct.pack("<iH", counts, 0x0F)
                bus.send(
                    can.Message(arbitration_id=0x200 + s.node_id, is_extended_id=False, data=data)
                )
            bus.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b""))
            seen: set[int] = set()
            while len(seen) < len(tpdo_ids):
                r = bus.recv(max(0.0, due - time.perf_counter()))
                if r is None:
                    break
                if r.arbitration_id in tpdo_ids:
                    seen.add(r.arbitration_id)
            late += len(seen) < len(tpdo_ids)
            rest = due - time.perf_counter()
            if rest > 0:
                time.sleep(rest)  # the master's cycle clock, not a poll
        return n, late, time.perf_counter() - t0, time.process_time() - c0


def bench_slcan_rtt(n_cycles: int) -> np.ndarray:
    """Round-trip times (s) of ``n_cycles`` cycles through the slcan bridge."""
    import threading

    from drivers.sim.slcan_bridge import SlcanBridge

    channel = f"bench-{uuid.uuid4().hex[:8]}"
    stop = threading.Event()
    with (
        SlcanBridge(channel=channel) as bridge,
        can.Bus(interface="virtual", channel=channel) as peer,
    ):

        def echo() -> None:
            while not stop.is_set():
                m = peer.recv(0.05)
                if m is not None and m.arbitration_id == 0x80:
                    for i in range(6):
                        peer.send(can.Message(arbitration_id=0x181 + i, is_extended_id=False,
                                              data=bytes(8)))  # fmt: skip

        thread = threading.Thread(target=echo, daemon=True)
        thread.start()
        from can.interfaces.slcan import slcanBus

        client = slcanBus(channel=bridge.url, bitrate=1_000_000, sleep_after_open=0)
        try:
            client.get_version(1.0)  # the bridge has opened the channel
            out = np.zeros(n_cycles)
            for k in range(n_cycles):
                t0 = time.perf_counter()
                for i in range(6):
                    client.send(can.Message(arbitration_id=0x201 + i, is_extended_id=False,
                                            data=bytes(6)))  # fmt: skip
                client.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b""))
                seen = 0
                while seen < 6:
                    m = client.recv(1.0)
                    if m is None:
                        break
                    seen += 0x181 <= m.arbitration_id <= 0x186
                out[k] = time.perf_counter() - t0
            return out
        finally:
            stop.set()
            client.shutdown()
            thread.join(1.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.sim.bench", description=__doc__)
    ap.add_argument("--rate", type=float, default=500.0, help="SYNC rate of the bus bench (Hz)")
    ap.add_argument("--seconds", type=float, default=4.0, help="duration of the bus bench (s)")
    ap.add_argument("--cycles", type=int, default=5000, help="cycles of the per-SYNC bench")
    args = ap.parse_args(argv)
    per = bench_per_sync(args.cycles)
    print(f"per-SYNC work, 6 drives + RH06 physics + 6 TPDOs: {per * 1e6:.0f} us "
          f"({per * args.rate * 100:.1f}% of a core at {args.rate:.0f} Hz)")  # fmt: skip
    n, late, wall, cpu = bench_bus(args.rate, args.seconds)
    print(f"virtual bus at {args.rate:.0f} Hz, 6 drives: {late} of {n} cycles late "
          f"(a TPDO missing when the next cycle was due); master+sim CPU "
          f"{cpu / wall * 100:.0f}% of a core")  # fmt: skip
    rtt = bench_slcan_rtt(200) * 1e3
    print(f"slcan bridge round trip (6 RPDO + SYNC out, 6 TPDO back): median "
          f"{np.median(rtt):.2f} ms, p99 {np.percentile(rtt, 99):.2f} ms")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
