"""Raw bytes in and out: the :class:`Transport` interface, its UDP, serial and in-memory
implementations, and the ``udpin:`` / ``udpout:`` / ``serial:`` endpoints that choose one.

They replace pymavlink ``mavutil``'s UDP and serial classes; :class:`.link.MavlinkLink`
does the MAVLink framing on top.  A transport that cannot be opened raises :class:`LinkError`, a
malformed endpoint :class:`ConfigError`.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from companion.errors import ConfigError, LinkError

__all__ = [
    "Address",
    "Transport",
    "UdpServerTransport",
    "UdpClientTransport",
    "SerialTransport",
    "MemoryTransport",
    "Endpoint",
    "parse_endpoint",
    "open_transport",
]

Address = tuple[str, int] | str

_UDP_MAX = 65535


class Transport(Protocol):
    """Raw bytes in and out.  ``datagram`` is True when every ``recv`` item is one packet."""

    datagram: bool

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]: ...

    def send(self, data: bytes) -> None: ...

    def close(self) -> None: ...


def _drain(sock: socket.socket, timeout_s: float) -> list[tuple[bytes, Address]]:
    """Wait up to ``timeout_s`` for a datagram, then take every one already queued."""
    out: list[tuple[bytes, Address]] = []
    ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
    if not ready:
        return out
    while True:
        try:
            data, addr = sock.recvfrom(_UDP_MAX)
        except OSError:  # nothing more queued, or e.g. ICMP port unreachable: not fatal
            return out
        out.append((data, addr))


class UdpServerTransport:
    """``udpin``: bind ``host:port``; replies go to :attr:`peer`, set by the owner once it has
    accepted a packet from that address (a stranger's datagram never redirects our output)."""

    datagram = True

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"udpin:{host}:{port}: cannot bind: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self.address = self.sock.getsockname()

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        return _drain(self.sock, timeout_s)

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return
        with contextlib.suppress(BlockingIOError, InterruptedError):
            self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self.sock.close()


class UdpClientTransport:
    """``udpout``: one socket on an ephemeral port sending every datagram to each destination;
    answers from any of them are received on the same socket."""

    datagram = True

    def __init__(self, destinations: Iterable[tuple[str, int]]) -> None:
        self.destinations = list(destinations)
        if not self.destinations:
            raise LinkError("udpout: at least one destination is needed")
        resolved = []
        for host, port in self.destinations:  # sendto's errors are ignored later: resolve now
            try:
                info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
            except (OSError, UnicodeError) as exc:
                why = getattr(exc, "strerror", None) or exc
                raise LinkError(f"udpout:{host}:{port}: cannot resolve the host: {why}") from None
            resolved.append(info[0][4][:2])  # the address, once: sendto would look it up again
        self.destinations = resolved
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        loopback = all(h.startswith("127.") for h, _ in self.destinations)  # resolved above
        self.sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))  # not on the LAN if not needed
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        return _drain(self.sock, timeout_s)

    def send(self, data: bytes) -> None:
        for dest in self.destinations:
            # a destination nobody listens on is normal (the GCS is not started yet)
            with contextlib.suppress(OSError):
                self.sock.sendto(data, dest)

    def send_except(self, data: bytes, source: Address) -> None:
        """Send to every destination but ``source`` (routing a frame on)."""
        for dest in self.destinations:
            if _same_endpoint(dest, source):
                continue
            with contextlib.suppress(OSError):
                self.sock.sendto(data, dest)

    def close(self) -> None:
        self.sock.close()


def _same_endpoint(dest: tuple[str, int], source: Address) -> bool:
    if not isinstance(source, tuple):
        return False
    host = "127.0.0.1" if dest[0] == "localhost" else dest[0]
    return (host, dest[1]) == (source[0], source[1])


class SerialTransport:
    """A serial device (e.g. ``/dev/ttyACM0``) in raw mode via termios; a byte stream."""

    datagram = False

    def __init__(self, device: str, baud: int) -> None:
        import termios
        import tty

        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise LinkError(f"serial {device}: unsupported baud rate {baud}")
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"serial {device}: cannot open: {exc.strerror or exc}") from None
        self.device = device
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # a pty or a pipe: no line settings, bytes still flow

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        if not ready:
            return []
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            raise LinkError(f"serial {self.device}: read failed: {exc.strerror or exc}") from None
        return [(data, self.device)] if data else []

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view and time.monotonic() < deadline:
            try:
                view = view[os.write(self.fd, view) :]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.05)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class MemoryTransport:
    """In-process test double: :meth:`pair` gives two connected ends; :meth:`inject` queues raw
    bytes as if received from ``address``."""

    datagram = True

    def __init__(self, address: Address = "memory") -> None:
        self.address = address
        self.inbox: deque[tuple[bytes, Address]] = deque()
        self.other: MemoryTransport | None = None
        self.sent: list[bytes] = []
        self.closed = False
        self.connected = True  # False: sends are dropped (a cable pulled)

    @classmethod
    def pair(cls) -> tuple[MemoryTransport, MemoryTransport]:
        a, b = cls("memory-a"), cls("memory-b")
        a.other, b.other = b, a
        return a, b

    def inject(self, data: bytes, address: Address = "attacker") -> None:
        self.inbox.append((bytes(data), address))

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        out = list(self.inbox)
        self.inbox.clear()
        return out

    def send(self, data: bytes) -> None:
        self.sent.append(bytes(data))
        if self.connected and self.other is not None and not self.other.closed:
            self.other.inbox.append((bytes(data), self.address))

    def close(self) -> None:
        self.closed = True


@dataclass(frozen=True)
class Endpoint:
    """Where a link goes: ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``serial:DEVICE:BAUD``."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str, *, default_kind: str = "udpout") -> Endpoint:
    """``udpin:H:P``, ``udpout:H:P``, ``serial:DEV[:BAUD]`` or bare ``H:P`` (``default_kind``)."""
    parts = text.split(":")
    if parts[0] == "serial":
        if len(parts) not in (2, 3) or not parts[1]:
            raise ConfigError(f"endpoint {text!r}: expected serial:DEVICE[:BAUD]")
        baud = _int_in(parts[2], 1, 10_000_000, text) if len(parts) == 3 else 115200
        return Endpoint("serial", device=parts[1], baud=baud)
    if parts[0] in ("udpin", "udpout", "udp"):
        kind = "udpin" if parts[0] in ("udpin", "udp") else "udpout"
        parts = parts[1:]
    else:
        kind = default_kind
    if len(parts) != 2 or not parts[0]:
        raise ConfigError(f"endpoint {text!r}: expected [udpin:|udpout:]HOST:PORT")
    return Endpoint(kind, host=parts[0], port=_int_in(parts[1], 1, 65535, text))


def _int_in(text: str, lo: int, hi: int, where: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"endpoint {where!r}: {text!r} is not an integer") from None
    if not lo <= value <= hi:
        raise ConfigError(f"endpoint {where!r}: {value} is outside [{lo}, {hi}]")
    return value


def open_transport(endpoints: list[Endpoint]) -> Transport:
    """One transport for the endpoints: a udpin, a serial device, or several udpout targets."""
    kinds = {e.kind for e in endpoints}
    if not endpoints:
        raise ConfigError("no endpoint given")
    if kinds == {"udpout"}:
        return UdpClientTransport((e.host, e.port) for e in endpoints)
    if len(endpoints) != 1:
        raise ConfigError("several endpoints are only supported for udpout")
    e = endpoints[0]
    if e.kind == "udpin":
        return UdpServerTransport(e.host, e.port)
    return SerialTransport(e.device, e.baud)
