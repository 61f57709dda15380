"""A non-blocking transport for one :class:`~protocol.mavlink.link.MavLink`, with MAVProxy's
connection strings (``tcp:``, ``tcpin:``, ``udpin:``, ``udpout:``, a serial device).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import select
import socket
from typing import Any

from protocol.errors import MavlinkError
from protocol.mavlink.link import MavLink, MAVLinkMessage

log = logging.getLogger(__name__)




def parse_url(url: str) -> tuple[str, str, int]:
    """Split a MAVProxy-style connection string into ``(kind, host_or_device, port_or_baud)``.

    ``tcp:HOST:PORT`` (client), ``tcpin:HOST:PORT`` (server), ``udpin:HOST:PORT`` (bind and
    answer the last sender), ``udpout:HOST:PORT`` (send there), ``udp:`` = ``udpin:``, and a
    serial device ``/dev/ttyX[,BAUD]`` or ``serial:/dev/ttyX:BAUD`` (default 57600 baud).
    """
    u = url.strip()
    for prefix in ("tcpin:", "tcp:", "udpin:", "udpout:", "udp:"):
        if u.startswith(prefix):
            rest = u[len(prefix) :]
            host, _, port = rest.rpartition(":")
            if not port.isdigit() or not (0 < int(port) < 65536):
                raise MavlinkError(f"{url!r}: expected {prefix}HOST:PORT")
            kind = "udpin" if prefix == "udp:" else prefix[:-1]
            return kind, host or "0.0.0.0", int(port)
    if u.startswith("serial:"):
        u = u[len("serial:") :]
        dev, _, baud = u.rpartition(":")
        if not dev:
            dev, baud = u, "57600"
    elif u.startswith("/") or u.upper().startswith("COM"):
        dev, _, baud = u.partition(",")
        baud = baud or "57600"
    else:
        raise MavlinkError(f"unknown MAVLink connection string {url!r}")
    if not baud.isdigit():
        raise MavlinkError(f"{url!r}: bad baud rate {baud!r}")
    return "serial", dev, int(baud)


class MavConnection:
    """A non-blocking transport carrying one :class:`MavLink`.

    Use :meth:`recv` (returns parsed messages, waiting up to ``timeout_s`` wall seconds) and
    :meth:`send`. TCP clients reconnect on their own after the peer drops; ``tcpin`` serves
    one client at a time; ``udpin`` answers the last sender. :meth:`fileno` allows selectors.
    """

    def __init__(self, url: str, link: MavLink) -> None:
        self.url = url
        self.link = link
        self.kind, self.host, self.port = parse_url(url)
        self._sock: socket.socket | None = None
        self._listen: socket.socket | None = None
        self._serial: Any = None
        self._peer: tuple[str, int] | None = None
        self.reconnects = 0
        self._open()

    def _open(self) -> None:
        try:
            if self.kind == "tcp":
                self._connect_tcp()
            elif self.kind == "tcpin":
                ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                ls.bind((self.host, self.port))
                ls.listen(1)
                ls.setblocking(False)
                self._listen = ls
            elif self.kind in ("udpin", "udpout"):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                if self.kind == "udpin":
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    s.bind((self.host, self.port))
                else:
                    self._peer = (self.host, self.port)
                s.setblocking(False)
                self._sock = s
            else:
                try:
                    import serial  # pyserial, optional
                except ImportError:
                    raise MavlinkError("serial links need pyserial") from None
                self._serial = serial.Serial(self.host, self.port, timeout=0)
        except OSError as exc:
            raise MavlinkError(f"cannot open {self.url}: {exc}") from None

    def _connect_tcp(self) -> None:
        s = socket.create_connection((self.host, self.port), timeout=5.0)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
        self._sock = s

    def fileno(self) -> int:
        if self._serial is not None:
            return int(self._serial.fileno())
        s = self._sock or self._listen
        return s.fileno() if s is not None else -1

    @property
    def lost(self) -> bool:
        """The stream to the peer closed (``tcp``: it reconnects on the next use). A
        datagram, serial or listening link is never lost: a silent peer is noticed by the
        caller's HEARTBEAT timeout, and ``udpin`` with no peer yet is only waiting."""
        return self.kind == "tcp" and self._sock is None

    @property
    def waits_for_peer(self) -> bool:
        """The link is a socket or port the peer comes to (``udpin``, ``tcpin``, serial):
        reopening it does not bring a silent peer back."""
        return self.kind in ("udpin", "tcpin", "serial")

    @property
    def connected(self) -> bool:
        if self.kind == "udpin":
            return self._peer is not None
        return self._sock is not None or self._serial is not None

    def _drop(self, why: str) -> None:
        log.info("%s: connection lost (%s)", self.url, why)
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        self._sock = None

    def _ensure(self) -> None:
        if self._sock is not None or self._serial is not None:
            return
        if self.kind == "tcp":
            try:
                self._connect_tcp()
                self.reconnects += 1
            except OSError:
                return
        elif self.kind == "tcpin" and self._listen is not None:
            try:
                s, _ = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(False)
            self._sock = s

    def recv(self, timeout_s: float = 0.0) -> list[MAVLinkMessage]:
        """Messages received within ``timeout_s`` wall seconds (at least one read attempt)."""
        self._ensure()
        fd = self.fileno()
        if fd < 0:
            return []
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return []
        if not ready:
            return []
        if self.kind == "tcpin" and self._sock is None:
            self._ensure()
            return []
        data = b""
        try:
            if self._serial is not None:
                data = self._serial.read(65536)
            elif self.kind in ("udpin", "udpout"):
                assert self._sock is not None
                data, addr = self._sock.recvfrom(65536)
                if self.kind == "udpin":
                    self._peer = addr
            else:
                assert self._sock is not None
                data = self._sock.recv(65536)
                if not data:
                    self._drop("peer closed")
                    return []
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            if self.kind in ("tcp", "tcpin"):
                self._drop(str(exc))
            return []
        return self.link.feed(data)

    def send(self, msg: MAVLinkMessage) -> bool:
        """Encode and send; False (and nothing raised) if there is no peer right now."""
        self._ensure()
        buf = self.link.encode(msg)
        try:
            if self._serial is not None:
                self._serial.write(buf)
            elif self.kind in ("udpin", "udpout"):
                if self._peer is None or self._sock is None:
                    return False
                self._sock.sendto(buf, self._peer)
            else:
                if self._sock is None:
                    return False
                self._sock.sendall(buf)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:
            if exc.errno in (errno.ECONNREFUSED,) and self.kind.startswith("udp"):
                return False
            if self.kind in ("tcp", "tcpin"):
                self._drop(str(exc))
            return False
        return True

    def close(self) -> None:
        for s in (self._sock, self._listen):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        if self._serial is not None:
            with contextlib.suppress(Exception):
                self._serial.close()
        self._sock = self._listen = self._serial = None

    def __enter__(self) -> MavConnection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
