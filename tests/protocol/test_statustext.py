"""Long STATUSTEXTs: chunks out (MAVLink 2's id and chunk_seq), one text back."""

from __future__ import annotations

import pytest

from protocol import mavlink as pm
from protocol.errors import MavlinkError
from protocol.mavlink.statustext import CHUNK, TextAssembler, TextIds, statustext_chunks


def _over_the_wire(msgs: list, sysid: int = 1, comp: int = 191) -> list:  # type: ignore[type-arg]
    tx, rx = pm.MavLink(sysid, comp), pm.MavLink(255, 190)
    return [rx.feed(tx.encode(m))[0] for m in msgs]


@pytest.mark.parametrize("n", [0, 1, 49, 50, 51, 99, 100, 101, 250])
def test_any_length_comes_back_whole(n: int) -> None:
    text = "".join(chr(ord("a") + k % 26) for k in range(n))
    msgs = statustext_chunks(4, text, 9)
    if n <= CHUNK:
        assert len(msgs) == 1 and msgs[0].id == 0
    else:
        assert all(m.id == 9 for m in msgs)
        assert [m.chunk_seq for m in msgs] == list(range(len(msgs)))
        assert len(msgs[-1].text) < CHUNK  # the end (an empty chunk after a full one)
    asm = TextAssembler(lambda: 0.0)
    outs = [asm.feed(m) for m in _over_the_wire(msgs)]
    assert outs[-1] == (4, text) and all(o is None for o in outs[:-1])


def test_chunks_in_any_order_and_from_two_senders_are_kept_apart() -> None:
    a = _over_the_wire(statustext_chunks(6, "A" * 120, 1), sysid=1)
    b = _over_the_wire(statustext_chunks(6, "B" * 70, 1), sysid=2)
    asm = TextAssembler(lambda: 0.0)
    got = [asm.feed(m) for m in (a[2], b[0], a[0], b[1], a[1])]
    assert got == [None, None, None, (6, "B" * 70), (6, "A" * 120)]


def test_a_text_whose_chunks_stop_is_dropped_and_ids_wrap() -> None:
    now = [0.0]
    asm = TextAssembler(lambda: now[0], timeout_s=5.0)
    first = _over_the_wire(statustext_chunks(6, "x" * 120, 3))
    assert asm.feed(first[0]) is None
    now[0] = 6.0
    assert asm.feed(_over_the_wire(statustext_chunks(6, "short", 0))[0]) == (6, "short")
    assert asm.dropped == 1
    ids = TextIds()
    ids._last = 0xFFFE
    assert [ids.next() for _ in range(3)] == [0xFFFF, 1, 2]
    with pytest.raises(MavlinkError, match="id"):
        statustext_chunks(6, "y" * 60, 0)
    long = statustext_chunks(6, "z" * 1000, 5)
    text = long[-1].text
    assert len(long) == 8 and "..." in (text.decode() if isinstance(text, bytes) else text)
