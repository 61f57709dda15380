"""UTC times as people write them: UNIX seconds or ISO 8601 with a zone. Pure (no clock
reads), so that message code can parse a reading's time without the clocks' threads."""

from __future__ import annotations

import datetime


def parse_utc(text: str) -> float:
    """A mission start time: UNIX seconds, or ISO 8601 with a zone (``2026-12-16T10:00:00Z``).
    Raises ValueError with the reason."""
    t = text.strip()
    try:
        return float(t)
    except ValueError:
        pass
    try:
        d = datetime.datetime.fromisoformat(t.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"{text!r} is neither UNIX seconds nor an ISO 8601 time") from None
    if d.tzinfo is None:
        raise ValueError(f"{text!r} has no time zone (add Z for UTC)")
    return d.timestamp()
