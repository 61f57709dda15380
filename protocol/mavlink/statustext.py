"""Long STATUSTEXTs: MAVLink 2's chunks (``id``, ``chunk_seq``) out, and back into one text.

A STATUSTEXT carries at most :data:`CHUNK` characters. A longer text goes out as a sequence
of chunks that share a nonzero ``id`` (one per text and sender) and count ``chunk_seq`` from
0; the last chunk is shorter than :data:`CHUNK` characters (an empty one follows a text whose
length is a multiple of it), which is how MAVProxy and other receivers know the text is
complete. A text that fits is one message with ``id`` 0, as before.
:class:`TextAssembler` puts chunks back together, per sender and id, and gives up on a text
whose chunks stop coming (``timeout_s``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MavlinkError

#: characters of text one STATUSTEXT carries
CHUNK = 50
#: the most chunks a text is cut into (longer text is cut off, with "...")
MAX_CHUNKS = 8


def statustext_chunks(severity: int, text: str, text_id: int
                      ) -> list[mavlink2.MAVLink_statustext_message]:
    """``text`` as STATUSTEXT messages: one with ``id`` 0 if it fits, else chunks with
    ``id`` ``text_id`` (1..65535). Non-ASCII characters become '?'."""
    raw = text.encode("ascii", "replace")
    if len(raw) <= CHUNK:
        return [mavlink2.MAVLink_statustext_message(severity, raw, 0, 0)]
    if not 0 < text_id <= 0xFFFF:
        raise MavlinkError(f"text_id {text_id}: a chunked STATUSTEXT needs an id in 1..65535")
    if len(raw) > CHUNK * MAX_CHUNKS - 1:
        raw = raw[:CHUNK * MAX_CHUNKS - 4] + b"..."
    parts = [raw[i:i + CHUNK] for i in range(0, len(raw), CHUNK)]
    if len(parts[-1]) == CHUNK:
        parts.append(b"")  # the end: a chunk shorter than CHUNK
    return [mavlink2.MAVLink_statustext_message(severity, p, text_id, k)
            for k, p in enumerate(parts)]


class TextIds:
    """The ``id`` of each chunked text one sender sends: 1, 2, ... 65535, 1, ..."""

    def __init__(self) -> None:
        self._last = 0

    def next(self) -> int:
        self._last = self._last % 0xFFFF + 1
        return self._last


def _text(m: mavlink2.MAVLink_statustext_message) -> str:
    t = m.text
    if isinstance(t, bytes):
        t = t.decode("ascii", "replace")
    return str(t).split("\x00", 1)[0]


@dataclass
class _Pending:
    severity: int
    started_s: float
    chunks: dict[int, str] = field(default_factory=dict)
    count: int | None = None


class TextAssembler:
    """Whole texts from STATUSTEXT messages (see the module docstring); ``clock`` gives
    seconds (a text whose chunks stop for ``timeout_s`` is dropped, counted in
    :attr:`dropped`)."""

    def __init__(self, clock: Callable[[], float], timeout_s: float = 5.0) -> None:
        self.clock = clock
        self.timeout_s = timeout_s
        self._pending: dict[tuple[int, int, int], _Pending] = {}
        self.dropped = 0

    def feed(self, m: mavlink2.MAVLink_statustext_message) -> tuple[int, str] | None:
        """One STATUSTEXT; ``(severity, text)`` once a text is complete, else None."""
        now = self.clock()
        for k in [k for k, p in self._pending.items() if now - p.started_s > self.timeout_s]:
            del self._pending[k]
            self.dropped += 1
        text_id = int(getattr(m, "id", 0) or 0)
        text = _text(m)
        if text_id == 0:
            return int(m.severity), text
        key = (m.get_srcSystem(), m.get_srcComponent(), text_id)
        p = self._pending.setdefault(key, _Pending(int(m.severity), now))
        seq = int(getattr(m, "chunk_seq", 0) or 0)
        p.chunks[seq] = text
        if len(text) < CHUNK:
            p.count = seq + 1
        if p.count is not None and all(k in p.chunks for k in range(p.count)):
            del self._pending[key]
            return p.severity, "".join(p.chunks[k] for k in range(p.count))
        return None
