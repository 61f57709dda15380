"""One MAVLink 2 link: a robust byte-stream parser and an encoder over one ``MAVLink`` object.

Why not ``mavutil``: its ``mavlink_connection`` picks the dialect and MAVLink version from
process-global state (``MAVLINK20`` in the environment at import time) and hides the parser.
Holding one ``MAVLink`` object per link keeps several links (with different signing keys and
counters) in one process independent.
"""

from __future__ import annotations

import hashlib
import logging
from typing import TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.mavlink.signing import setup_signing

log = logging.getLogger(__name__)

MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message
_STX_V1 = mavlink2.PROTOCOL_MARKER_V1
_STX_V2 = mavlink2.PROTOCOL_MARKER_V2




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
