"""``daq sim serve``: a simulated cell in its own process, reached over loopback.

Two transports:

``slcan`` (default): the process runs a :class:`drivers.sim.cell.SimCell` on a private
``virtual`` channel and a :class:`drivers.sim.slcan_bridge.SlcanBridge` that speaks the
slcan ASCII protocol on TCP ``127.0.0.1:PORT``. A recorder configured with
``interface = "slcan"``, ``channel = "socket://127.0.0.1:PORT"`` then talks to it exactly
as to a USB-CAN adapter on the cell PC, arrival stamps and all.

``link`` (``--link``): the cell's bus is the listening end of a
:mod:`drivers.bus.simlink` on UDP ``127.0.0.1:PORT``; a recorder configured with
``interface = "simlink"``, ``channel = "127.0.0.1:PORT"`` gets the drives' answers with
their wire times, as from an adapter that stamps on the wire, while the drives run on
their own CPU time, as hardware drives do.

Only loopback addresses are accepted; the server stops on SIGINT/SIGTERM.
"""

from __future__ import annotations

import contextlib
import gc
import ipaddress
import logging
import os
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from daq.config import CellConfig
from daq.errors import ConfigError, InputError
from drivers.spec import BusSpec
from ident.kit.atomic import write_text_atomic

__all__ = ["log_handler_times", "make_sim_cell", "serve", "sim_effects", "true_params_path",
           "urdf_truth"]

log = logging.getLogger(__name__)


def true_params_path(cfg: CellConfig) -> Path:
    """The simulator's truth file, ``true_params.toml`` next to the cell config, where a
    simulation needs one (``daq sim fleet`` draws its robots around it).

    :raises ConfigError: the file is missing.
    """
    p = cfg.folder / "true_params.toml"
    if not p.is_file():
        raise ConfigError(f"{p}: the simulated fleet needs its true parameters file.")
    return p


def urdf_truth(cfg: CellConfig, model: Any, names: Sequence[str]) -> Any:
    """The simulated robot of a cell without ``true_params.toml``: the URDF's inertials
    (:meth:`TrueParameters.from_urdf`), said in a warning; refused when they hold no mass."""
    from drivers.sim.truth import TrueParameters

    path = cfg.folder / "true_params.toml"
    true = TrueParameters.from_urdf(model, names)
    if not np.any(true.dynamic[:, 0] > 0.0):
        raise ConfigError(
            f"{path} is missing and {cfg.robot_urdf} gives the joints {', '.join(names)} no "
            "mass: the simulated robot would carry no load (every torque 0); write the true "
            "parameters file.")
    log.warning("%s is missing: the simulated robot has the inertials of %s, no rotor inertia, "
                "no friction and no current noise", path, cfg.robot_urdf.name)
    return true


def make_sim_cell(
    cfg: CellConfig,
    bus: BusSpec,
    *,
    inject: Sequence[str] = (),
    q0: np.ndarray | None = None,
    seed: int = 0,
) -> Any:
    """A not-yet-entered :class:`drivers.sim.cell.SimCell` for ``cfg`` on ``bus``.

    The plant (:class:`drivers.sim.plant.Plant`) from the config's URDF,
    ``true_params.toml``, the drives' gains and ``cfg.sim`` (preset, effects, rate); without
    that file the URDF's own inertials, no rotor inertia, no friction, no current noise, and
    a warning saying so (a URDF without mass is refused: that robot would carry no load).
    ``inject`` fault strings (``heartbeat_stop:node=2:at=100``) go to its fault plan.
    """
    from drivers.sim.cell import SimCell
    from drivers.sim.errors import SimError
    from drivers.sim.faults import FaultPlan
    from drivers.sim.plant import Plant
    from drivers.sim.truth import TrueParameters, build_model, current_noise

    names = list(cfg.joint_names)
    model, _ = build_model(cfg.robot_urdf, names)
    path = cfg.folder / "true_params.toml"
    if path.is_file():
        true = TrueParameters.from_toml(path, model, names)
        noise_a = current_noise(path, names)
    else:
        true = urdf_truth(cfg, model, names)
        noise_a = np.zeros(len(names))
    try:
        effects = sim_effects(cfg)
    except SimError as exc:
        raise ConfigError(f"{cfg.path}: {exc}.") from exc
    physics = Plant(cfg.robot_urdf, cfg.joints, true, effects=effects, current_noise_a=noise_a,
                    rate_hz=cfg.sim.plant_rate_hz, seed=seed, preset=cfg.sim.preset)
    faults = FaultPlan.parse(",".join(inject)) if inject else None
    return SimCell(bus, cfg.joints, cfg.eds, physics=physics, faults=faults, q0=q0, seed=seed)


def sim_effects(cfg: CellConfig) -> Any:
    """The :class:`drivers.sim.effects.Effects` of ``cfg.sim``: its preset with its switches."""
    from drivers.sim.effects import preset

    return preset(cfg.sim.preset).with_switches(**dict(cfg.sim.effects))


def log_handler_times(sim: Any, slow_s: float = 0.010) -> None:
    """One warning line: the SYNC handler's p50 / p99 / max and, of the handlers slower
    than ``slow_s``, how much was lock wait, CPU and time off the CPU (preempted)."""
    h = sim.handler_times()
    if not len(h):
        return
    wall, lock, cpu = h[:, 0], h[:, 1], h[:, 2]
    slow = wall > slow_s
    off = np.maximum(wall - lock - cpu, 0.0)
    log.warning("simulated cell: %d SYNCs served, handler p50 %.0f us, p99 %.0f us, max %.1f ms; "
                "%d slower than %.0f ms: lock %.1f ms, cpu %.1f ms, off-cpu %.1f ms in total "
                "(the slowest: lock %.1f, cpu %.1f, off-cpu %.1f ms)", sim.sync_count,
                1e6 * np.percentile(wall, 50), 1e6 * np.percentile(wall, 99), 1e3 * wall.max(),
                int(slow.sum()), 1e3 * slow_s, 1e3 * lock[slow].sum(), 1e3 * cpu[slow].sum(),
                1e3 * off[slow].sum(), *(1e3 * x[int(np.argmax(wall))] for x in (lock, cpu, off)))


def _check_loopback(host: str) -> None:
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = host == "localhost"
    if not ok:
        raise InputError(f"--host {host}: the simulated cell serves on loopback addresses only.")


def serve(
    cfg: CellConfig,
    *,
    host: str = "127.0.0.1",
    port: int = 0,
    inject: Sequence[str] = (),
    seed: int = 0,
    ready_file: str | os.PathLike[str] | None = None,
    stop: threading.Event | None = None,
    link: bool = False,
    device_stamps: bool = True,
) -> int:
    """Serve until SIGINT/SIGTERM (or ``stop`` is set); returns the exit status (0).

    ``link``: serve over a simlink (UDP) instead of slcan (TCP); see the module docstring.
    ``device_stamps``: the slcan bridge offers its Lawicel ``Z1`` time stamps.
    ``ready_file``: the listening port is written there (atomically) once the
    bridge accepts connections (the link listens), so a parent process can wait for it.
    """
    _check_loopback(host)
    if not 0 <= port <= 65535:
        raise InputError(f"--port {port}: not a TCP port number.")
    from daq.record_plan import cell_limits, sim_rest_pose
    from drivers.sim.slcan_bridge import SlcanBridge

    _, limits = cell_limits(cfg)
    q0 = sim_rest_pose(limits.with_margin(cfg.margin))
    stop = stop or threading.Event()
    channel = f"dynid-serve-{os.getpid()}"
    bus = BusSpec(interface="virtual", channel=channel, bitrate=cfg.bus.bitrate)
    if link:
        bus = BusSpec(interface="simlink", channel=f"{host}:{port}", bitrate=cfg.bus.bitrate,
                      options={"listen": True})
    old: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        with contextlib.ExitStack() as stack:
            sim = stack.enter_context(make_sim_cell(cfg, bus, inject=inject, q0=q0, seed=seed))
            # what the set-up built (pinocchio, six object dictionaries, canopen, the
            # imports) outlives the run: out of the collector's reach, a full collection
            # scans only what the cycles create (this process's own; in a recorder's process
            # drivers.realtime freezes the same way while its SYNC loop runs)
            gc.freeze()
            if link:
                actual = int(sim.bus_port)
                log.warning("simulated cell serving a simlink on %s:%d", host, actual)
            else:
                bridge = stack.enter_context(SlcanBridge(host, port, channel,
                                                         device_stamps=device_stamps))
                actual = int(getattr(bridge, "port", port))
                log.warning("simulated cell serving slcan on socket://%s:%d", host, actual)
            if ready_file is not None:
                write_text_atomic(ready_file, f"{actual}\n")
            stop.wait()
            log_handler_times(sim)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    return 0
