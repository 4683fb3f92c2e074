"""``daq bus scan``, ``commission`` and ``lss``: the first commands on a new cell.

``scan`` lists the nodes that answer on the configured bus (NMT state, 0x1000, 0x1018
identity, 0x1017 heartbeat) and what differs from the cell configuration and the EDS/DCF
files (:mod:`drivers.cell.scan`); exit status 0 when everything matches, 1 when something
differs or a configured node is silent. ``commission --dry-run`` lists, per drive, what
start-up will check (0x1018) and download from its DCF, in order, without a bus
(:mod:`drivers.drive.commissioning`; ``daq record`` does the download at every start).
``lss`` inquires the identity of a single fresh drive, or, given a drive's identity, sets
its node id and bit rate (:mod:`drivers.drive.lss`).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
from typing import Any

__all__ = ["register"]

_channels = itertools.count()


def _config(args: argparse.Namespace) -> Any:
    from daq.config import load_config

    return load_config(args.config, os.environ, {
        "bus.interface": args.interface, "bus.channel": args.channel,
        "bus.bitrate": args.bitrate,
    })


def _hex(value: int | None, width: int = 8) -> str:
    return "?" if value is None else f"0x{value:0{width}X}"


def _cmd_scan(args: argparse.Namespace) -> int:
    from drivers.cell.scan import scan
    from drivers.spec import BusSpec

    cfg = _config(args)
    bus = cfg.bus
    with contextlib.ExitStack() as stack:
        if args.sim:
            from drivers.sim.cell import SimCell

            bus = BusSpec("virtual", f"dynid-scan-{os.getpid()}-{next(_channels)}",
                          cfg.bus.bitrate)
            stack.enter_context(SimCell(bus, cfg.joints, cfg.eds))
        report = scan(bus, cfg.joints, cfg.eds_for, listen_s=args.listen)
    print(f"{bus.interface} {bus.channel!r} at {bus.bitrate} bit/s: "
          f"{sum(n.answered for n in report.nodes)} nodes answered in {report.listened_s:.1f} s "
          f"(heard {report.heard.describe()})")
    print(f"{'node':>4}  {'joint':<10} {'NMT':<16} {'0x1000':<10} {'vendor':<10} "
          f"{'product':<10} {'revision':<10} {'serial':<10} {'hb ms':>5}  status")
    for n in report.nodes:
        ident = n.identity
        nmt = n.nmt_state or ("no heartbeat" if n.answered else "-")
        hb = "?" if n.heartbeat_ms is None else str(n.heartbeat_ms)
        status = "ok" if n.ok else "; ".join(n.differences)
        print(f"{n.node_id:>4}  {n.joint or '-':<10} {nmt:<16} {_hex(n.device_type):<10} "
              f"{_hex(ident.get(1)):<10} {_hex(ident.get(2)):<10} {_hex(ident.get(3)):<10} "
              f"{_hex(ident.get(4)):<10} {hb:>5}  {status}")
    return 0 if report.ok else 1


def _cmd_commission(args: argparse.Namespace) -> int:
    from drivers.drive.commissioning import (
        IDENTITY_FIELDS,
        download_plan,
        expected_identity,
        format_plan,
        read_dcf,
    )
    from drivers.errors import ConfigurationError

    if not args.dry_run:
        raise ConfigurationError(
            "daq bus commission only lists (--dry-run): the download itself happens at the "
            "start of every daq record")
    import canopen

    cfg = _config(args)
    for j in cfg.joints:
        dcf = read_dcf(j.dcf, j.node_id) if j.dcf is not None else []
        try:
            od = canopen.import_od(str(cfg.eds_for(j)), j.node_id)
        except Exception as exc:
            od = None
            print(f"drive {j.node_id}: its EDS cannot be read ({exc})")
        expected = expected_identity(j, dcf, od)
        checks = ", ".join(f"{IDENTITY_FIELDS[s][1]} 0x{v:08X} ({src})"
                           for s, (v, src) in sorted(expected.items())) or "nothing"
        print(f"drive {j.node_id} ({j.name}): identity checked: {checks}")
        if j.dcf is None:
            print(f"drive {j.node_id}: no DCF configured, nothing to download")
            continue
        for line in format_plan(j.node_id, j.dcf, download_plan(dcf)):
            print(line)
    return 0


def _cmd_lss(args: argparse.Namespace) -> int:
    from drivers.drive.lss import LssIdentity, configure, inquire

    cfg = _config(args)
    if args.node_id is None:
        ident = inquire(cfg.bus)
        print(f"LSS slave: vendor 0x{ident.vendor_id:08X}, product 0x{ident.product_code:08X}, "
              f"revision 0x{ident.revision_number:08X}, serial 0x{ident.serial_number:08X}, "
              f"node id {ident.node_id}")
        return 0
    parts = (args.vendor, args.product, args.revision, args.serial)
    if any(p is None for p in parts):
        from drivers.errors import ConfigurationError

        raise ConfigurationError(
            "--node-id needs the drive's full identity: --vendor, --product, --revision and "
            "--serial (daq bus lss without --node-id inquires it from a single fresh drive)")
    ident = LssIdentity(*(int(str(p), 0) for p in parts))
    configure(cfg.bus, ident, args.node_id, bitrate=args.set_bitrate)
    print(f"node id {args.node_id}" + ("" if args.set_bitrate is None
                                       else f" and {args.set_bitrate} bit/s")
          + " stored; they take effect at the drive's next power-on")
    return 0


def bus_flags(sp: argparse.ArgumentParser) -> None:
    """The flags that say which cell and bus a subcommand talks to (``daq record``,
    ``daq sim serve``, ``daq bus ...``): one definition for all of them."""
    sp.add_argument("--config", metavar="TOML",
                    help="cell TOML (default $DYNID_CONFIG or the RH06 fixture)")
    sp.add_argument("--interface", metavar="NAME",
                    help="bus interface (overrides env and file)")
    sp.add_argument("--channel", metavar="CHANNEL",
                    help="bus channel (overrides env and file)")
    sp.add_argument("--bitrate", type=int, metavar="BIT/S", help="bus bitrate, bit/s")


def register(subparsers: Any) -> None:
    """Add ``bus`` with ``scan`` and ``commission`` to the ``daq`` argparse tree."""
    bus = subparsers.add_parser("bus", help="what is on the CAN bus; commissioning listing",
                                description="What is on the CAN bus: scan, the "
                                "commissioning listing, LSS.")
    sub = bus.add_subparsers(dest="bus_command", metavar="COMMAND", required=True)

    s = sub.add_parser("scan", help="list the nodes that answer and what differs from the config",
                       description="List the CANopen nodes that answer on the bus (identity, "
                       "heartbeat) and what differs from the cell configuration.")
    bus_flags(s)
    s.add_argument("--sim", action="store_true", help="scan an in-process simulated cell")
    s.add_argument("--listen", type=float, default=0.3, metavar="S",
                   help="listen this long for answers, s (0.3)")
    s.set_defaults(func=_cmd_scan)

    c = sub.add_parser("commission", help="list what start-up checks and downloads (DCF)",
                       description="List what the start-up checks on every drive and the "
                       "objects it downloads (the DCF); nothing is written to a drive.")
    bus_flags(c)
    c.add_argument("--dry-run", action="store_true", help="list only (required)")
    c.set_defaults(func=_cmd_commission)

    lss = sub.add_parser("lss", help="LSS: inquire a fresh drive, or set its node id/bit rate",
                         description="LSS (CiA 305): inquire a single fresh drive's identity "
                         "and node id, or give the drive with a given identity a node id "
                         "and bit rate and store them.")
    bus_flags(lss)
    lss.add_argument("--node-id", type=int, metavar="ID",
                     help="node id to give the drive (else: inquire)")
    lss.add_argument("--set-bitrate", type=int, metavar="BIT/S",
                     help="bit rate to give it, bit/s")
    for name in ("vendor", "product", "revision", "serial"):
        lss.add_argument(f"--{name}", metavar="HEX", help=f"its 0x1018 {name} (e.g. 0xFB)")
    lss.set_defaults(func=_cmd_lss)
