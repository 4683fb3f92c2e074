"""What a bus channel *is*, whatever its spelling: the names the one-master lock is taken on.

Two recorders must never share a bus, and a lock compared by the channel's spelling let
``socket://127.0.0.1:P`` and ``socket://localhost:P``, or ``/dev/serial/by-id/usb-…`` and
``/dev/ttyACM0``, both in. :func:`channel_identities` names a channel by what it resolves to:

- a TCP channel (pyserial's ``socket://`` and ``rfc2217://`` URLs, a slcan adapter behind a
  bridge): ``tcp:ADDRESS:PORT`` for *every* address the host name resolves to
  (``localhost`` is both ``::1`` and ``127.0.0.1`` on most hosts; locking each means two
  spellings that share any address collide, the safe side);
- a UDP link (``simlink``'s ``HOST:PORT``): ``udp:ADDRESS:PORT`` the same way;
- a device path (``/dev/…``, ``COM8``; a ``@baud`` suffix dropped): ``dev:`` and its
  ``realpath`` (symbolic links such as ``/dev/serial/by-id/…`` followed);
- any other channel (a SocketCAN interface, a virtual channel, a vendor's channel name):
  ``INTERFACE:CHANNEL`` as the interface names it (a SocketCAN name is the kernel's
  interface, so ``can0`` is ``can0`` for every spelling that opens it).

A name that does not resolve (no DNS, no such device yet) keeps its spelling: the bus
will then fail to open anyway, and nothing is refused that could run.
"""

from __future__ import annotations

import ipaddress
import os
import re
import socket

__all__ = ["channel_identities", "device_identity", "network_identities"]

_URL = re.compile(r"^(?P<scheme>[a-z][a-z0-9+.-]*)://(?P<rest>.*)$", re.IGNORECASE)
_TCP_SCHEMES = frozenset({"socket", "rfc2217"})


def _split_host_port(text: str) -> tuple[str, int] | None:
    """``"host:port"`` / ``"[v6]:port"`` (a path or query after it ignored) -> pair, or None."""
    text = re.split(r"[/?#]", text, maxsplit=1)[0]
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        return None
    host = host.strip("[]")
    return (host, int(port)) if host else None


def _addresses(host: str, kind: int) -> list[str]:
    """Every address ``host`` resolves to (numeric, canonical form); ``[host]`` when none."""
    try:
        return [str(ipaddress.ip_address(host))]
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, type=kind)
    except (OSError, UnicodeError):
        return [host.lower()]
    found = {str(ipaddress.ip_address(str(info[4][0]).split("%")[0])) for info in infos}
    return sorted(found) or [host.lower()]


def network_identities(scheme: str, host: str, port: int) -> tuple[str, ...]:
    """``scheme:ADDRESS:PORT`` for every address of ``host`` (``scheme`` ``tcp`` or ``udp``)."""
    kind = socket.SOCK_STREAM if scheme == "tcp" else socket.SOCK_DGRAM
    return tuple(f"{scheme}:{a}:{port}" for a in _addresses(host, kind))


def device_identity(path: str) -> str:
    """``dev:`` and the device's real path (a ``@baud`` suffix dropped, links followed)."""
    path = path.split("@", 1)[0]
    return f"dev:{os.path.realpath(path) if path.startswith('/') else path.upper()}"


def _is_device(channel: str) -> bool:
    return channel.startswith("/") or re.fullmatch(r"COM\d+(@\d+)?", channel, re.I) is not None


def channel_identities(interface: str, channel: object, *,
                       udp_host_port: bool = False) -> tuple[str, ...]:
    """The identities of one bus channel (see the module docstring), sorted, at least one.

    :param udp_host_port: a bare ``HOST:PORT`` channel is a UDP link (``simlink``).
    """
    text = str(channel).strip()
    url = _URL.match(text)
    if url is not None and url["scheme"].lower() in _TCP_SCHEMES:
        pair = _split_host_port(url["rest"])
        if pair is not None:
            return network_identities("tcp", *pair)
    if udp_host_port:
        pair = _split_host_port(text)
        if pair is not None:
            return network_identities("udp", *pair)
    if url is None and _is_device(text):
        return (device_identity(text),)
    return (f"{interface.strip().lower()}:{text}",)

