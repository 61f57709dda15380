"""MAVLink helpers over pymavlink's generated ``ardupilotmega`` MAVLink 2 dialect.

Everything MAVLink in the project goes through this module:

* ArduPilot flight-mode numbers for Copter and Plane (:data:`COPTER_MODES`, :data:`PLANE_MODES`,
  :func:`mode_number`, :func:`mode_name`);
* guided setpoints: :func:`position_target_global_int` (``SET_POSITION_TARGET_GLOBAL_INT``,
  frame ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``, position-only type mask) and
  :func:`do_reposition` (``MAV_CMD_DO_REPOSITION`` as ``COMMAND_INT``, what ArduPlane wants);
* the companion computer's HEARTBEAT (:func:`companion_heartbeat`);
* MAVLink 2 signing from a key file (:func:`load_signing_key`, :func:`setup_signing`);
* :class:`MavLink` -- one pymavlink ``MAVLink`` object per link: feeds received bytes to
  ``parse_buffer``, survives and counts every kind of bad input, and encodes messages;
* :class:`MavConnection` -- a non-blocking transport (``tcp:``, ``tcpin:``, ``udpin:``,
  ``udpout:``, serial device) for one :class:`MavLink`, with MAVProxy's connection strings.

Why not ``mavutil``: its ``mavlink_connection`` picks the dialect and MAVLink version from
process-global state (``MAVLINK20`` in the environment at import time) and hides the parser.
Holding one ``MAVLink`` object per link keeps several links (with different signing keys and
counters) in one process independent. :class:`MavConnection` is a small non-blocking
transport written for this; it is what the agent uses.

Signing keys (:func:`load_signing_key`): a key file holds either

* exactly 32 bytes that are not all printable text -- the raw key (a random key is
  practically never all printable, and a 32-character passphrase stays a passphrase);
* 64 hexadecimal characters (surrounding whitespace ignored) -- the key in hex;
* anything else -- a passphrase; the key is ``sha256(passphrase.strip())``, which is what
  MAVProxy's ``signing setup <passphrase>`` and Mission Planner use.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import logging
import math
import select
import socket
import string
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import ProtocolError

log = logging.getLogger(__name__)


class MavlinkError(ProtocolError):
    """Bad MAVLink helper input: unknown mode, invalid setpoint, unreadable key, bad URL."""


#: the dialect module; use its constants (``mavlink2.MAV_CMD_...``) and message classes
mav = mavlink2
MAVLinkMessage = mavlink2.MAVLink_message

# --------------------------------------------------------------------------------------------
# ArduPilot mode numbers (ArduCopter/mode.h, ArduPlane/mode.h)

COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
    "AUTOROTATE": 26, "AUTO_RTL": 27,
}  # fmt: skip
PLANE_MODES: dict[str, int] = {
    "MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5,
    "FBWB": 6, "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12,
    "TAKEOFF": 13, "AVOID_ADSB": 14, "GUIDED": 15, "QSTABILIZE": 17, "QHOVER": 18,
    "QLOITER": 19, "QLAND": 20, "QRTL": 21, "QAUTOTUNE": 22, "QACRO": 23, "THERMAL": 24,
    "LOITER_ALT_QLAND": 25,
}  # fmt: skip
VEHICLE_KINDS = ("plane", "copter")


def mode_table(vehicle: str) -> dict[str, int]:
    """Mode name -> ArduPilot custom_mode for ``vehicle`` in ``("plane", "copter")``."""
    if vehicle == "plane":
        return PLANE_MODES
    if vehicle == "copter":
        return COPTER_MODES
    raise MavlinkError(f"unknown vehicle kind {vehicle!r}; expected one of {VEHICLE_KINDS}")


def mode_number(name: str, vehicle: str) -> int:
    """ArduPilot custom_mode number of mode ``name`` (case-insensitive)."""
    table = mode_table(vehicle)
    try:
        return table[name.upper()]
    except KeyError:
        raise MavlinkError(f"{vehicle} has no mode {name!r}; known: {sorted(table)}") from None


def mode_name(number: int, vehicle: str) -> str:
    """Mode name for an ArduPilot custom_mode number; ``"MODE(n)"`` if unknown."""
    for k, v in mode_table(vehicle).items():
        if v == number:
            return k
    return f"MODE({number})"


def vehicle_kind(mav_type: int) -> str:
    """``"copter"`` for multirotor MAV_TYPEs, otherwise ``"plane"``."""
    multirotor = {
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_TYPE_HEXAROTOR, mavlink2.MAV_TYPE_OCTOROTOR,
        mavlink2.MAV_TYPE_TRICOPTER, mavlink2.MAV_TYPE_COAXIAL, mavlink2.MAV_TYPE_HELICOPTER,
        mavlink2.MAV_TYPE_DODECAROTOR,
    }  # fmt: skip
    return "copter" if mav_type in multirotor else "plane"


# --------------------------------------------------------------------------------------------
# setpoints and the companion heartbeat

#: SET_POSITION_TARGET_* type mask using only x/y/z (ignore velocity, acceleration, yaw, rate)
POSITION_ONLY_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
#: the bits that say "x/y/z are not used"
POSITION_IGNORE_BITS = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
COMPANION_COMPONENT = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
_STX_V1 = mavlink2.PROTOCOL_MARKER_V1
_STX_V2 = mavlink2.PROTOCOL_MARKER_V2


def _deg_e7(deg: float, what: str, limit: float) -> int:
    if not math.isfinite(deg) or abs(deg) > limit:
        raise MavlinkError(f"{what} {deg!r} is not a valid angle (|x| <= {limit})")
    return int(round(deg * 1e7))


def position_target_global_int(
    target_system: int,
    target_component: int,
    lat_deg: float,
    lon_deg: float,
    rel_alt_m: float,
    *,
    time_boot_ms: int = 0,
) -> mavlink2.MAVLink_set_position_target_global_int_message:
    """A position-only guided setpoint, altitude relative to home (ArduPilot GUIDED)."""
    if not math.isfinite(rel_alt_m):
        raise MavlinkError(f"altitude {rel_alt_m!r} is not finite")
    return mavlink2.MAVLink_set_position_target_global_int_message(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY_TYPE_MASK,
        _deg_e7(lat_deg, "latitude", 90), _deg_e7(lon_deg, "longitude", 180), float(rel_alt_m),
        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def do_reposition(
    target_system: int,
    target_component: int,
    lat_deg: float,
    lon_deg: float,
    rel_alt_m: float,
    *,
    ground_speed_mps: float = -1.0,
    loiter_radius_m: float = 0.0,
    change_mode: bool = True,
) -> mavlink2.MAVLink_command_int_message:
    """``MAV_CMD_DO_REPOSITION`` as COMMAND_INT, frame GLOBAL_RELATIVE_ALT_INT.

    ``change_mode`` sets ``MAV_DO_REPOSITION_FLAGS_CHANGE_MODE`` so the autopilot switches
    to GUIDED itself. ArduPlane accepts DO_REPOSITION only as COMMAND_INT.
    """
    if not math.isfinite(rel_alt_m):
        raise MavlinkError(f"altitude {rel_alt_m!r} is not finite")
    flags = mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if change_mode else 0
    return mavlink2.MAVLink_command_int_message(
        target_system, target_component, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_CMD_DO_REPOSITION, 0, 0,
        float(ground_speed_mps), float(flags), float(loiter_radius_m), math.nan,
        _deg_e7(lat_deg, "latitude", 90), _deg_e7(lon_deg, "longitude", 180), float(rel_alt_m),
    )  # fmt: skip


def companion_heartbeat() -> mavlink2.MAVLink_heartbeat_message:
    """The HEARTBEAT a companion computer sends (send it from component 191)."""
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
        mavlink2.MAV_STATE_ACTIVE, 3,
    )  # fmt: skip


def command_long(
    target_system: int, target_component: int, command: int, *params: float, confirmation: int = 0
) -> mavlink2.MAVLink_command_long_message:
    """A COMMAND_LONG with up to 7 params (missing ones are 0)."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    if len(p) != 7:
        raise MavlinkError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    return mavlink2.MAVLink_command_long_message(
        target_system, target_component, command, confirmation, *p
    )


def text_of(field: bytes | str) -> str:
    """A fixed-size MAVLink char field (NUL padded) as text."""
    if isinstance(field, bytes):
        field = field.decode("utf-8", "replace")
    return field.split("\x00", 1)[0]


# --------------------------------------------------------------------------------------------
# signing

#: MAVLink 2 signing timestamps count 10 us units since 2015-01-01 00:00 UTC
SIGNING_EPOCH_UNIX_S = 1420070400


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte signing key from ``path`` (raw, hex or passphrase; see module doc)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MavlinkError(f"cannot read signing key file {p}: {exc}") from None
    if len(data) == 32 and not _is_text(data):
        return data
    text = data.decode("utf-8", "replace").strip()
    if not text:
        raise MavlinkError(f"signing key file {p} is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def _is_text(data: bytes) -> bool:
    return all(32 <= b < 127 or b in (9, 10, 13) for b in data)


def signing_timestamp(unix_s: float) -> int:
    """The MAVLink 2 signing timestamp for a wall-clock time."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def setup_signing(
    m: mavlink2.MAVLink,
    key: bytes,
    *,
    unix_s: float,
    link_id: int = 0,
    sign_outgoing: bool = True,
    allow_unsigned: Callable[[mavlink2.MAVLink, int], bool] | None = None,
) -> None:
    """Enable MAVLink 2 signing on one ``MAVLink`` object.

    Incoming unsigned or badly signed packets are then rejected by the parser unless
    ``allow_unsigned(mav, msgid)`` says otherwise. ``unix_s`` (wall time, injected) seeds the
    outgoing timestamp so peers accept the stream.
    """
    if len(key) != 32:
        raise MavlinkError(f"a signing key has 32 bytes, got {len(key)}")
    m.signing.secret_key = bytes(key)
    m.signing.sign_outgoing = sign_outgoing
    m.signing.link_id = int(link_id) & 0xFF
    m.signing.timestamp = signing_timestamp(unix_s)
    m.signing.allow_unsigned_callback = allow_unsigned


# --------------------------------------------------------------------------------------------
# a link: parser + encoder


class _SignedMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink with one fix to incoming signature checks.

    pymavlink records a stream's timestamp *before* it verifies the signature, so one forged
    frame with a large timestamp makes every later genuine frame of that stream look
    replayed (a denial of service by anyone on the link). Here a timestamp is recorded only
    once the signature matched.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        sg = self.signing
        assert sg.secret_key is not None
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream_key = (msgbuf[-13], srcSystem, srcComponent)
        last = sg.stream_timestamps.get(stream_key)
        if last is not None and timestamp <= last:
            return False  # replayed or reordered
        if last is None and timestamp + 6000 * 1000 < sg.timestamp:
            return False  # a new stream more than a minute behind us
        h = hashlib.sha256()
        h.update(sg.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        sg.stream_timestamps[stream_key] = timestamp
        sg.timestamp = max(sg.timestamp, timestamp)
        return True


class _NullFile:
    def write(self, _b: bytes) -> None:  # pragma: no cover - never used, we pack ourselves
        pass


class MavLink:
    """One MAVLink 2 link: a byte-stream parser and an encoder over one ``MAVLink`` object.

    :meth:`feed` never raises on bad input: bad prefixes, truncated frames, wrong CRCs,
    unknown message ids and rejected signatures are dropped, counted in
    :attr:`rx_errors` / :attr:`rx_bad_signature`, and logged at debug level.
    """

    def __init__(
        self,
        src_system: int,
        src_component: int,
        *,
        name: str = "link",
        signing_key: bytes | None = None,
        signing_unix_s: float = 0.0,
        link_id: int = 0,
    ) -> None:
        self.name = name
        self.mav = _SignedMAVLink(_NullFile(), src_system, src_component)
        self.mav.robust_parsing = True
        if signing_key is not None:
            setup_signing(self.mav, signing_key, unix_s=signing_unix_s, link_id=link_id)
        self.rx_msgs = 0
        self.rx_errors = 0
        self.rx_bad_signature = 0
        self.tx_msgs = 0
        self.tx_bytes = 0
        self.last_error = ""

    @property
    def signing(self) -> bool:
        return self.mav.signing.secret_key is not None

    def feed(self, data: bytes) -> list[MAVLinkMessage]:
        """Parse received bytes; return the good messages in order.

        After a frame that fails (bad CRC, bad flags, unknown id -- unknown ids are dropped and
        counted, their CRC cannot be checked) the parser resumes at the byte after that
        frame's start marker, so one corrupted or fake length byte does not
        swallow the good frames behind it (pymavlink alone skips the whole claimed length).
        """
        out: list[MAVLinkMessage] = []
        mv = self.mav
        try:
            m = mv.parse_char(data)
            if m is None and self._bad_v2_header():
                m = mv.parse_char(b"")
            while m is not None:
                unknown = isinstance(m, mavlink2.MAVLink_unknown)
                if unknown or m.get_type() == "BAD_DATA":
                    # an unknown id has no CRC_EXTRA, so pymavlink cannot check its CRC:
                    # it is as likely a fake frame as a foreign one; treat it as bad bytes
                    if unknown:
                        reason = f"unknown message id {m.get_msgId()}"
                        bad = bytes(m.get_msgbuf())
                    else:
                        reason = str(getattr(m, "reason", ""))
                        bad = bytes(getattr(m, "data", b""))
                    if "signature" in reason.lower():
                        self.rx_bad_signature += 1
                    elif len(bad) > 1 and bad[0] in (_STX_V1, _STX_V2):
                        # resync: re-scan from the byte after the failed frame's marker
                        mv.buf = bytearray(bad[1:]) + mv.buf[mv.buf_index :]
                        mv.buf_index = 0
                        mv.expected_length = mavlink2.HEADER_LEN_V1 + 2
                    self._bad(reason)
                else:
                    self.rx_msgs += 1
                    out.append(m)
                m = mv.parse_char(b"")
                if m is None and self._bad_v2_header():
                    m = mv.parse_char(b"")
        except Exception as exc:  # pymavlink raises MAVError, struct.error, IndexError, ...
            self._bad(f"{type(exc).__name__}: {exc}")
            self._reset_parser()
        return out

    def _bad_v2_header(self) -> bool:
        """Drop a MAVLink 2 start marker whose incompat flags are invalid (as the C parser does
        at the header), instead of waiting for the bogus length's worth of bytes."""
        mv = self.mav
        i = mv.buf_index
        while len(mv.buf) - i >= 3 and mv.buf[i] == _STX_V2 and mv.buf[i + 2] & ~0x01:
            i += 1
        if i == mv.buf_index:
            return False
        self._bad("invalid incompat_flags in header")
        mv.buf_index = i
        mv.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return True

    def _bad(self, reason: str) -> None:
        self.rx_errors += 1
        self.last_error = reason
        log.debug("%s: dropped bad MAVLink input: %s", self.name, reason)

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def encode(self, msg: MAVLinkMessage) -> bytes:
        """Pack ``msg`` with this link's system/component id, sequence and signature."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.tx_msgs += 1
        self.tx_bytes += len(buf)
        return bytes(buf)


# --------------------------------------------------------------------------------------------
# a transport for one link (agent side)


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
