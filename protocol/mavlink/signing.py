"""MAVLink 2 signing: keys from a file, the signing timestamp, signing one ``MAVLink`` object.

A key file holds either

* exactly 32 bytes that are not all printable text -- the raw key (a random key is
  practically never all printable, and a 32-character passphrase stays a passphrase);
* 64 hexadecimal characters (surrounding whitespace ignored) -- the key in hex;
* anything else -- a passphrase; the key is ``sha256(passphrase.strip())``, which is what
  MAVProxy's ``signing setup <passphrase>`` and Mission Planner use.
"""

from __future__ import annotations

import hashlib
import string
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError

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
