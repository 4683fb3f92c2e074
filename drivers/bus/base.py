"""The one small abstract class every CAN bus backend implements, and the one that opens
any python-can interface through python-can's own factory, :func:`can.Bus`."""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from types import TracebackType
from typing import Any, ClassVar

import can

from drivers.errors import BusError, ConfigurationError
from drivers.spec import BusSpec

__all__ = ["BusBackend", "PythonCanBackend"]

log = logging.getLogger(__name__)


class BusBackend(ABC):
    """Opens one python-can bus from a :class:`BusSpec`.

    Subclasses set :attr:`name` and implement :meth:`_open`. :meth:`open` turns python-can's
    (and the OS's) failures into :class:`BusError` (bad settings into
    :class:`ConfigurationError`), raised ``from`` the original exception. The backend is a
    context manager; :meth:`shutdown` is idempotent.
    """

    name: ClassVar[str] = ""
    #: what its frames' time stamps are: "host" (wire time, host wall clock), "adapter"
    #: (the adapter's own clock) or "arrival" (when the host read the frame)
    STAMPS: ClassVar[str] = "host"
    #: it can hand the master's own frames back, stamped like received ones
    #: (python-can's ``receive_own_messages``): the SYNC's own stamp on the bus
    OWN_ECHO: ClassVar[bool] = False
    #: the cell asks for that echo unless told otherwise; False: only when it needs it
    #: (a SYNC produced by the bus, :mod:`drivers.cycle.producer`) or the bus options ask
    ECHO_BY_DEFAULT: ClassVar[bool] = True

    def __init__(self, spec: BusSpec) -> None:
        self.spec = spec
        self.bus: can.BusABC | None = None

    @abstractmethod
    def _open(self) -> can.BusABC:
        """Create the python-can bus (may raise python-can / OS exceptions)."""

    def _kwargs(self, **defaults: Any) -> dict[str, Any]:
        kw = dict(defaults)
        kw.update(self.spec.options)
        return kw

    def open(self) -> can.BusABC:
        """Open the bus (once) and return it."""
        if self.bus is not None:
            return self.bus
        where = f"{self.name} channel {self.spec.channel!r}"
        try:
            self.bus = self._open()
        except (ValueError, TypeError) as exc:
            raise ConfigurationError(f"cannot open CAN {where}: bad setting ({exc})") from exc
        except can.CanInitializationError as exc:
            if isinstance(exc.__cause__, (ValueError, TypeError)):  # python-can's error_check
                raise ConfigurationError(
                    f"cannot open CAN {where}: bad setting ({str(exc.__cause__).rstrip('.')})"
                ) from exc
            raise BusError(f"cannot open CAN {where}: {exc}") from exc
        except (can.CanError, OSError, ImportError, AttributeError) as exc:
            raise BusError(f"cannot open CAN {where}: {exc}") from exc
        except Exception as exc:  # an interface's own code (a plugin's too) is foreign code:
            # python-can 4.6's kvaser raises NameError without its CANlib, for one
            raise BusError(
                f"cannot open CAN {where}: the interface failed ({type(exc).__name__}: {exc})"
            ) from exc
        log.info("opened CAN %s at %d bit/s", where, self.spec.bitrate)
        return self.bus

    def shutdown(self) -> None:
        """Close the bus; safe to call more than once."""
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError) as exc:
                log.warning("closing CAN %s %r failed: %s", self.name, self.spec.channel, exc)

    def __enter__(self) -> can.BusABC:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.shutdown()


class PythonCanBackend(BusBackend):
    """Any interface in python-can's registry, opened with
    ``can.Bus(interface=name, channel=..., bitrate=..., **options)``.

    :func:`drivers.bus.backend_class` makes one subclass per interface name, with
    :attr:`STAMPS` and :attr:`OWN_ECHO` from :data:`drivers.bus.TRAITS`. python-can
    fills settings the spec lacks from its own configuration (``can.rc``, ``CAN_*``
    environment variables, ``~/.canrc``) and ignores ones an interface does not use
    (socketcan's bit rate is set with ``ip link``).
    """

    def _open(self) -> can.BusABC:
        return can.Bus(
            interface=self.name,
            channel=self.spec.channel,
            **self._kwargs(bitrate=self.spec.bitrate),
        )
