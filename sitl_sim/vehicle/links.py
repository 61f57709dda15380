"""The vehicle's MAVLink links: listening ports, peers, their queues and writes, their rates.

A :class:`Link` is one peer: a TCP client (SERIAL0/SERIAL1) or the UDP ground-station
stream. What is sent to it is encoded at once and queued; :meth:`Link.flush` writes the
queue in one send (TCP, keeping what the socket did not take for the next write event) or
in datagrams of several frames (UDP). A peer that does not read loses messages beyond
:data:`MAX_OUTBUF_BYTES`, never the vehicle. Its stream intervals (sim seconds, per message
id) and their next due times belong to the link: rates are per link, as on ArduPilot.

:class:`LinkSet` holds the vehicle's sockets (event-driven, :mod:`selectors`): it binds the
ports, accepts clients, reads and parses what they send (each message goes to a callback),
writes the queues and drops peers that went away. It never reads a clock.
"""

from __future__ import annotations

import contextlib
import logging
import selectors
import socket
from collections.abc import Callable
from typing import Any

from protocol import mavlink as pm
from sitl_sim.vehicle.config import VehicleConfig, VehicleError

log = logging.getLogger(__name__)

MAX_OUTBUF_BYTES = 256 * 1024  # a client that does not read loses messages beyond this
_DATAGRAM_BYTES = 1400


class Link:
    """One MAVLink peer: a TCP client or the UDP GCS stream, with its own rates."""

    __slots__ = ("link", "sock", "addr", "outq", "queued", "interval", "next_due", "name",
                 "dropped", "writing", "udp", "port")

    def __init__(self, link: pm.MavLink, sock: socket.socket, addr: Any, name: str,
                 interval: dict[int, float], udp: bool = False) -> None:
        self.link = link
        self.sock = sock
        self.addr = addr
        self.name = name
        self.outq: list[bytes] = []
        self.queued = 0
        self.interval = dict(interval)  # msgid -> sim seconds (0 = off)
        self.next_due: dict[int, float] = {}
        self.dropped = 0
        self.writing = False
        self.udp = udp
        #: the port it came on: ``serial0``, ``serial1`` or ``udp``
        self.port = "udp" if udp else name.partition(":")[0]

    @property
    def streaming(self) -> bool:
        """Some stream is on (ArduPilot sends its STATUSTEXTs to streaming links too)."""
        return any(iv > 0.0 for iv in self.interval.values())

    def queue(self, msg: Any) -> None:
        """Encode ``msg`` for this peer and queue it (dropped and counted past the cap)."""
        buf = self.link.encode(msg)
        if self.queued + len(buf) > MAX_OUTBUF_BYTES:
            self.dropped += 1  # a peer that does not read loses messages, not the vehicle
            return
        self.outq.append(buf)
        self.queued += len(buf)

    def queue_raw(self, buf: bytes) -> None:
        """Queue a frame as received elsewhere (routing forwards bytes unchanged)."""
        if self.queued + len(buf) > MAX_OUTBUF_BYTES:
            self.dropped += 1
            return
        self.outq.append(buf)
        self.queued += len(buf)

    def flush(self, sel: selectors.BaseSelector) -> str | None:
        """Write the queue; None, or why the TCP peer is gone (the caller drops it).

        A partial TCP write keeps the rest and registers for write events in ``sel``.
        """
        if self.udp:
            # several frames per datagram, as ArduPilot does; every MAVLink parser copes
            dgram: list[bytes] = []
            size = 0
            for b in self.outq:
                if size + len(b) > _DATAGRAM_BYTES and dgram:
                    self._sendto(b"".join(dgram))
                    dgram, size = [], 0
                dgram.append(b)
                size += len(b)
            if dgram:
                self._sendto(b"".join(dgram))
            self.outq.clear()
            self.queued = 0
            return None
        data = b"".join(self.outq)
        self.outq.clear()
        try:
            n = self.sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            return str(exc)
        if n < len(data):
            self.outq.append(data[n:])
            self.queued = len(data) - n
            if not self.writing:
                self.writing = True
                sel.modify(self.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, ("tcp", self))
        else:
            self.queued = 0
            if self.writing:
                self.writing = False
                sel.modify(self.sock, selectors.EVENT_READ, ("tcp", self))
        return None

    def _sendto(self, data: bytes) -> None:
        with contextlib.suppress(OSError):  # no GCS listening: ICMP errors are expected
            self.sock.sendto(data, self.addr)


class LinkSet:
    """The sockets and peers of vehicle ``sysid`` (see the module docstring).

    ``new_mavlink(name, link_id)`` makes a peer's parser/encoder (the signing set-up),
    ``intervals(port)`` gives the stream intervals a new peer on ``port`` (``serial0``,
    ``serial1`` or ``udp``) starts with and ``hello()`` the message a new TCP client gets at
    once (a HEARTBEAT).
    """

    def __init__(self, sysid: int, new_mavlink: Callable[[str, int], pm.MavLink],
                 intervals: Callable[[str], dict[int, float]],
                 hello: Callable[[], Any]) -> None:
        self.sysid = sysid
        self._new_mavlink = new_mavlink
        self._intervals = intervals
        self._hello = hello
        self.sel = selectors.DefaultSelector()
        self.links: list[Link] = []
        self._listeners: list[socket.socket] = []
        self.ports: dict[str, int] = {}
        self._rx_errors_closed = 0

    def open(self, cfg: VehicleConfig) -> None:
        """Bind SERIAL0/SERIAL1 (and the UDP stream); VehicleError if a port is taken."""
        c = cfg
        try:
            for name, off in (("serial0", 0), ("serial1", 2)):
                port = c.base_port + 10 * c.instance + off if c.base_port else 0
                ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                ls.bind((c.bind_host, port))
                ls.listen(8)
                ls.setblocking(False)
                self._listeners.append(ls)
                self.ports[name] = ls.getsockname()[1]
                self.sel.register(ls, selectors.EVENT_READ, ("listen", name))
            if c.gcs_udp:
                host, _, port_s = c.gcs_udp.rpartition(":")
                us = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                us.bind((c.bind_host if c.bind_host != "0.0.0.0" else "", 0))
                us.setblocking(False)
                udp = Link(self._new_mavlink("udp", 2), us, (host, int(port_s)), "udp",
                           self._intervals("udp"), udp=True)
                self.links.append(udp)
                self.sel.register(us, selectors.EVENT_READ, ("udp", udp))
                self.ports["udp_local"] = us.getsockname()[1]
        except OSError as exc:
            self.close()
            raise VehicleError(
                f"vehicle {self.sysid}: cannot bind {c.bind_host} ports "
                f"(base {c.base_port}, instance {c.instance}): {exc}"
            ) from None

    @property
    def clients(self) -> int:
        """Connected TCP clients."""
        return sum(1 for lk in self.links if not lk.udp)

    @property
    def rx_errors(self) -> int:
        """Bad MAVLink input dropped so far, over every link (closed ones included)."""
        return self._rx_errors_closed + sum(lk.link.rx_errors for lk in self.links)

    def poll(self, timeout_s: float, on_message: Callable[[Link, Any], None]) -> None:
        """Wait up to ``timeout_s`` wall seconds for socket events and serve them."""
        for key, mask in self.sel.select(timeout_s):
            kind, obj = key.data
            try:
                if kind == "listen":
                    self._accept(key.fileobj, obj)  # type: ignore[arg-type]
                elif kind == "tcp":
                    if mask & selectors.EVENT_READ:
                        self._read_tcp(obj, on_message)
                    if mask & selectors.EVENT_WRITE and obj in self.links:
                        self._flush(obj)
                elif kind == "udp":
                    self._read_udp(obj, on_message)
            except Exception:  # a peer's bad input must never end the vehicle
                log.exception("vehicle %d: error handling %s input", self.sysid, kind)

    def broadcast(self, msg: Any) -> None:
        """Queue ``msg`` on every link."""
        for lk in list(self.links):
            lk.queue(msg)

    def flush_all(self) -> None:
        """Write every link's queue (those waiting for a write event wait for it)."""
        for lk in list(self.links):
            if lk.outq and not lk.writing:
                self._flush(lk)

    def close(self) -> None:
        for ls in self._listeners:
            with contextlib.suppress(Exception):
                self.sel.unregister(ls)
            ls.close()
        for lk in self.links:
            self._rx_errors_closed += lk.link.rx_errors
            with contextlib.suppress(Exception):
                self.sel.unregister(lk.sock)
            lk.sock.close()
        self._listeners.clear()
        self.links.clear()
        with contextlib.suppress(Exception):
            self.sel.close()

    def _flush(self, lk: Link) -> None:
        why = lk.flush(self.sel)
        if why is not None:
            self._drop(lk, why)

    def _accept(self, ls: socket.socket, name: str) -> None:
        while True:
            try:
                s, addr = ls.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("accept on %s failed: %s", name, exc)
                return
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            lid = 0 if name == "serial0" else 1
            lk = Link(self._new_mavlink(f"{name}:{addr[1]}", lid), s, addr, f"{name}:{addr[1]}",
                      self._intervals(name))
            self.links.append(lk)
            self.sel.register(s, selectors.EVENT_READ, ("tcp", lk))
            log.info("vehicle %d: client %s connected on %s", self.sysid, addr, name)
            lk.queue(self._hello())

    def _drop(self, lk: Link, why: str) -> None:
        log.info("vehicle %d: client %s gone (%s)", self.sysid, lk.name, why)
        self._rx_errors_closed += lk.link.rx_errors
        with contextlib.suppress(Exception):
            self.sel.unregister(lk.sock)
        with contextlib.suppress(OSError):
            lk.sock.close()
        if lk in self.links:
            self.links.remove(lk)

    def _read_tcp(self, lk: Link, on_message: Callable[[Link, Any], None]) -> None:
        try:
            data = lk.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(lk, str(exc))
            return
        if not data:
            self._drop(lk, "closed")
            return
        for m in lk.link.feed(data):
            on_message(lk, m)

    def _read_udp(self, lk: Link, on_message: Callable[[Link, Any], None]) -> None:
        for _ in range(64):
            try:
                data, _addr = lk.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a GCS that is not there
                return
            for m in lk.link.feed(data):
                on_message(lk, m)
