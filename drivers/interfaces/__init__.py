"""Registry of CAN bus backends, chosen by name and imported only when asked for.

``open_bus(BusSpec("pcan", "PCAN_USBBUS1"))`` imports :mod:`drivers.interfaces.pcan` (and
with it python-can's PCAN module) only then. Names: see :data:`BACKENDS`. Multicast
interfaces are refused (a drive bus must be a real, ordered CAN bus); any other unknown
name too, with :class:`~drivers.errors.ConfigurationError`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from drivers.errors import ConfigurationError
from drivers.spec import BusSpec

if TYPE_CHECKING:
    import can

    from drivers.interfaces.base import BusBackend

__all__ = ["BACKENDS", "REFUSED", "backend_class", "make_backend", "open_bus"]

#: name -> (module, class) of the backend; the module is imported on first use.
BACKENDS: dict[str, tuple[str, str]] = {
    "socketcan": ("drivers.interfaces.socketcan", "SocketcanBackend"),
    "pcan": ("drivers.interfaces.pcan", "PcanBackend"),
    "kvaser": ("drivers.interfaces.kvaser", "KvaserBackend"),
    "slcan": ("drivers.interfaces.slcan", "SlcanBackend"),
    "virtual": ("drivers.interfaces.virtual", "VirtualBackend"),
}

#: python-can interfaces refused on purpose, with the reason.
REFUSED: dict[str, str] = {
    "udp_multicast": "it is a multicast emulation without CAN arbitration or ordering",
    "multicast": "it is a multicast emulation without CAN arbitration or ordering",
}


def backend_class(name: str) -> type[BusBackend]:
    """The backend class registered under ``name`` (imports its module now)."""
    key = name.strip().lower()
    if key in REFUSED:
        raise ConfigurationError(f"CAN interface {name!r} is refused: {REFUSED[key]}")
    if key not in BACKENDS:
        raise ConfigurationError(
            f"unknown CAN interface {name!r}; choose one of {', '.join(sorted(BACKENDS))}"
        )
    module, cls = BACKENDS[key]
    found: type[BusBackend] = getattr(importlib.import_module(module), cls)
    return found


def make_backend(spec: BusSpec) -> BusBackend:
    """A not yet opened backend for ``spec`` (a context manager)."""
    return backend_class(spec.interface)(spec)


def open_bus(spec: BusSpec) -> can.BusABC:
    """Open the CAN bus described by ``spec``.

    :raises ConfigurationError: unknown or refused interface name, bad setting.
    :raises BusError: the interface cannot be opened (raised from python-can's exception).
    """
    return make_backend(spec).open()
