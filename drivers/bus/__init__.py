"""CAN bus backends, chosen by name: python-can's own registry plus dynid's few additions.

Every interface python-can knows (:data:`can.interfaces.VALID_INTERFACES`: its built-in
ones and the plugins installed under its ``can.interface`` entry point) is opened through
``can.Bus(interface=name, channel=..., bitrate=..., **options)`` by
:class:`~drivers.bus.base.PythonCanBackend`; python-can imports the interface's
module only then. dynid keeps its own code only for what python-can lacks:

* ``virtual``: :class:`~drivers.bus.virtual.LeanVirtualBus` (cheaper per-receiver
  copy, sender stamps kept on request), on python-can's virtual channels;
* ``simlink``: the link to a simulated cell in another process (``daq sim serve --link``),
  :mod:`drivers.bus.simlink`;
* ``slcan``: python-can's slcan bus, with the ``socket://host:port`` habits turned off
  (:mod:`drivers.bus.slcan`);
* :data:`REFUSED`: python-can's multicast emulation, refused in one sentence;
* :data:`TRAITS`: what a known interface's time stamps are and whether it echoes the
  master's frames (:attr:`BusBackend.STAMPS`, :attr:`BusBackend.OWN_ECHO`).

:data:`BACKENDS` maps a name to dynid's own backend class (module imported on first
use); tests add their disturbing backends to it. Any other name raises
:class:`~drivers.errors.ConfigurationError` naming the valid choices (:func:`names`).
"""

from __future__ import annotations

import functools
import importlib
from typing import TYPE_CHECKING, Any

import can
import can.interfaces

from drivers.errors import ConfigurationError
from drivers.spec import BusSpec

if TYPE_CHECKING:
    from drivers.bus.base import BusBackend

__all__ = [
    "BACKENDS",
    "REFUSED",
    "TRAITS",
    "backend_class",
    "check_name",
    "make_backend",
    "names",
    "open_bus",
    "python_can_config",
]

#: dynid's own backends, consulted before python-can's registry: name -> (module, class)
BACKENDS: dict[str, tuple[str, str]] = {
    "simlink": ("drivers.bus.simlink", "SimLinkBackend"),
    "slcan": ("drivers.bus.slcan", "SlcanBackend"),
    "virtual": ("drivers.bus.virtual", "VirtualBackend"),
}

#: python-can interfaces refused on purpose, with the reason.
REFUSED: dict[str, str] = {
    "udp_multicast": "it is a multicast emulation without CAN arbitration or ordering",
    "multicast": "it is a multicast emulation without CAN arbitration or ordering",
}

#: python-can interface -> (STAMPS, OWN_ECHO) where known (read from python-can's
#: sources); any other interface is taken as "host" stamps without echoes, which every
#: bus can serve (``drivers.cycle.answers.StampMode.HOST``).
TRAITS: dict[str, tuple[str, bool]] = {
    "socketcan": ("host", True),  # kernel stamps; receive_own_messages via the socket
    "pcan": ("adapter", True),
    "kvaser": ("adapter", True),
    "robotell": ("arrival", False),  # stamps a frame with time.time() when read
}


def names() -> frozenset[str]:
    """Every interface name :func:`open_bus` accepts (python-can's and dynid's, not the
    refused ones)."""
    valid = set(can.interfaces.VALID_INTERFACES) | set(BACKENDS)
    return frozenset(valid - set(REFUSED))


def check_name(name: str) -> str:
    """The registry key of interface ``name`` (case-insensitive).

    :raises ConfigurationError: refused or unknown name (one sentence; the unknown one
        lists the valid choices).
    """
    key = name.strip().lower()
    if key in REFUSED:
        raise ConfigurationError(f"CAN interface {name!r} is refused: {REFUSED[key]}")
    if key not in BACKENDS and key not in can.interfaces.VALID_INTERFACES:
        raise ConfigurationError(
            f"unknown CAN interface {name!r}; choose one of {', '.join(sorted(names()))}"
        )
    return key


def backend_class(name: str) -> type[BusBackend]:
    """The backend class for interface ``name`` (dynid's own modules are imported now;
    python-can's interface module only when the bus is opened)."""
    key = check_name(name)
    if key in BACKENDS:
        module, cls = BACKENDS[key]
        found: type[BusBackend] = getattr(importlib.import_module(module), cls)
        return found
    return _python_can_backend(key)


@functools.cache
def _python_can_backend(key: str) -> type[BusBackend]:
    from drivers.bus.base import PythonCanBackend

    stamps, echo = TRAITS.get(key, ("host", False))
    attrs = {"name": key, "STAMPS": stamps, "OWN_ECHO": echo}
    return type(f"PythonCanBackend_{key}", (PythonCanBackend,), attrs)


def make_backend(spec: BusSpec) -> BusBackend:
    """A not yet opened backend for ``spec`` (a context manager)."""
    return backend_class(spec.interface)(spec)


def open_bus(spec: BusSpec) -> can.BusABC:
    """Open the CAN bus described by ``spec``.

    :raises ConfigurationError: unknown or refused interface name, bad setting.
    :raises BusError: the interface cannot be opened (raised from python-can's exception).
    """
    return make_backend(spec).open()


def python_can_config(path: str | None = None, context: str | None = None) -> dict[str, Any]:
    """python-can's own bus configuration (:func:`can.util.load_config`).

    Its sources, first wins: ``can.rc``, the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` /
    ``CAN_BITRATE`` / ``CAN_CONFIG`` environment variables, then the config file ``path``
    (default ``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``). ``interface``
    and ``channel`` are None where no source gives one.

    :raises ConfigurationError: python-can's configuration names an interface python-can
        does not have.
    """
    try:
        return dict(can.util.load_config(path=path, context=context))
    except can.CanInterfaceNotImplementedError as exc:
        if '"None"' not in str(exc):  # a name was given, python-can lacks it
            raise ConfigurationError(f"python-can's configuration: {exc}") from exc
    # no interface in any source: the other settings (channel, bitrate, ...) still count
    found = dict(can.util.load_config(path=path, config={"interface": "virtual"},
                                      context=context))
    found["interface"] = None
    return found
