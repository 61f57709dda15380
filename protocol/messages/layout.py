"""Payload layouts as data: one :class:`Layout` per message type, walked by generic code.

A layout lists a payload's fixed part in wire order, then its variable arrays in wire
order. The fixed part is packed with one :class:`struct.Struct`; its items are

* ``("name", "code")``: a message field sent as one struct value;
* :class:`Tup`: a tuple field sent as consecutive values (``cell = (ix, iy)``);
* :class:`Flags`: a u8 of flag bits, each a bool field or the presence of an optional array;
* :class:`Bool01`: a bool field sent as a u8 that must be 0 or 1;
* :class:`Count`: not a field; a length or side of the arrays, taken from them on encode.

An :class:`Array` gives its wire dtype and its shape, counts by name (``("n", 2)``).
:meth:`Layout.encode` and :meth:`Layout.decode` are the only code that writes or reads a
payload. Decode raises only :class:`~protocol.errors.MessageError` subclasses, in this
order: fixed part too short (or, for a message without arrays, too long), bad flag or 0/1
bytes, counts that contradict a presence flag or half-empty shapes, array bytes that do
not match the counts, non-0/1 bool array bytes; the message constructor checks the rest.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from operator import attrgetter
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.errors import InvalidFieldError, MalformedMessageError, TruncatedMessageError
from protocol.messages.schema import Message


@dataclass(frozen=True)
class Tup:
    """A tuple field ``name`` sent as ``parts``, (wire name, struct code) per element."""

    name: str
    parts: tuple[tuple[str, str], ...]

    def take(self, kw: dict[str, Any], what: str) -> None:
        """Replace the parts' wire values in ``kw`` by the tuple."""
        kw[self.name] = tuple([kw.pop(p) for p, _ in self.parts])


@dataclass(frozen=True)
class Flags:
    """A u8 ``name`` of flag ``bits`` (field -> mask); unknown bits are rejected on decode.

    A bit names a bool field (set when True) or an optional array (set when present).
    """

    name: str
    bits: Mapping[str, int]
    unknown: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "unknown", 0xFF & ~sum(self.bits.values()))

    def take(self, kw: dict[str, Any], what: str) -> None:
        """Replace the flag byte in ``kw`` by one bool per bit."""
        flags = kw.pop(self.name)
        if flags & self.unknown:
            raise InvalidFieldError(f"{what}: unknown flag bits {flags & self.unknown:#04x}")
        for n, b in self.bits.items():
            kw[n] = bool(flags & b)


@dataclass(frozen=True)
class Bool01:
    """A bool field sent as a u8 that must be 0 or 1."""

    name: str

    def take(self, kw: dict[str, Any], what: str) -> None:
        """Replace the byte in ``kw`` by a bool."""
        v = kw[self.name]
        if v > 1:
            raise InvalidFieldError(f"{what}: {self.name} must be 0/1, got {v}")
        kw[self.name] = bool(v)


@dataclass(frozen=True)
class Count:
    """A count ``name`` (struct ``code``) that sizes arrays; taken from them on encode."""

    name: str
    code: str


@dataclass(frozen=True)
class Array:
    """A variable array: wire ``dtype`` and ``shape`` (count names and fixed sizes).

    ``to`` is the decoded form: ``"int64"`` / ``"bool"`` (bytes must be 0/1) read-only
    arrays, ``"float32"`` / ``"float64"`` the array as read. An
    ``optional`` array is None when absent: when its :class:`Flags` bit is clear, or,
    without a flag, when all its counts are 0 (some but not all 0 is malformed).
    """

    name: str
    dtype: str
    shape: tuple[str | int, ...]
    to: str = "int64"
    optional: bool = False
    wire: np.dtype[Any] = field(init=False, repr=False, compare=False)
    counts: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "wire", np.dtype(self.dtype))
        object.__setattr__(self, "counts", tuple(d for d in self.shape if isinstance(d, str)))


Item = tuple[str, str] | Tup | Flags | Bool01 | Count
#: encodes one or more consecutive fixed values: (message, its arrays as sent) -> values
_Op = Callable[[Message, Sequence[NDArray[Any] | None]], Sequence[Any]]


def _slots(item: Item) -> tuple[tuple[str, str], ...]:
    """The (wire name, struct code) values ``item`` occupies in the fixed part."""
    if isinstance(item, tuple):
        return (item,)
    if isinstance(item, Tup):
        return item.parts
    if isinstance(item, Count):
        return ((item.name, item.code),)
    return ((item.name, "B"),)


class Layout:
    """The wire layout of message class ``cls`` (type code ``cls.TYPE``)."""

    def __init__(
        self, cls: type[Message], fixed: tuple[Item, ...], arrays: tuple[Array, ...] = ()
    ) -> None:
        self.cls = cls
        self.what = cls.TYPE.name
        self.fixed = fixed
        self.arrays = arrays
        slots = [s for item in fixed for s in _slots(item)]
        self.struct = struct.Struct("<" + "".join(code for _, code in slots))
        self._slot_names = tuple(name for name, _ in slots)
        self._special = tuple(i for i in fixed if isinstance(i, (Tup, Flags, Bool01)))
        self._counts = tuple(i.name for i in fixed if isinstance(i, Count))
        #: optional arrays whose presence is a flag bit
        self._flagged = {n for i in fixed if isinstance(i, Flags) for n in i.bits} & {
            a.name for a in arrays
        }
        #: counts that size an array that is always sent
        self._always_counts = {c for a in arrays if not a.optional for c in a.counts}
        self._check()
        self._ops = self._encode_ops()

    def _check(self) -> None:
        """Every field of ``cls`` is laid out exactly once; counts and arrays match up."""
        named = [a.name for a in self.arrays]
        for i in self.fixed:
            if isinstance(i, Flags):
                named += [n for n in i.bits if n not in self._flagged]
            elif not isinstance(i, Count):
                named.append(i[0] if isinstance(i, tuple) else i.name)
        want = [f.name for f in dataclasses.fields(self.cls)]
        used = {c for a in self.arrays for c in a.counts}
        if sorted(named) != sorted(want) or used != set(self._counts):
            raise TypeError(f"layout of {self.cls.__name__} does not match its fields")
        if any(not a.optional for a in self.arrays if a.name in self._flagged):
            raise TypeError(f"{self.cls.__name__}: a flag guards a non-optional array")
        if any(a.to not in _CONVERT for a in self.arrays):
            raise TypeError(f"{self.cls.__name__}: unknown array conversion")

    # --- encode ---------------------------------------------------------------------------

    def _encode_ops(self) -> tuple[_Op, ...]:
        """One op per run of plain fields and per special item, in wire order."""
        ops: list[_Op] = []
        run: list[str] = []

        def flush() -> None:
            if run:
                get = _getter(tuple(run))
                ops.append(lambda m, arrs: get(m))
                run.clear()

        for item in self.fixed:
            if isinstance(item, tuple):
                run.append(item[0])
                continue
            flush()
            ops.append(self._encode_op(item))
        flush()
        return tuple(ops)

    def _encode_op(self, item: Tup | Flags | Bool01 | Count) -> _Op:
        get = attrgetter(item.name)
        if isinstance(item, Tup):
            return lambda m, arrs: get(m)
        if isinstance(item, Bool01):
            return lambda m, arrs: (1 if get(m) else 0,)
        if isinstance(item, Flags):
            # a bool field sets its bit when True (looked up: bools -> byte), an array when sent
            fields = tuple(n for n in item.bits if n not in self._flagged)
            get_fields = _getter(fields)
            byte = {
                bools: sum(item.bits[n] for n, on in zip(fields, bools, strict=True) if on)
                for bools in itertools.product((False, True), repeat=len(fields))
            }
            names = [a.name for a in self.arrays]
            arr_bits = tuple((names.index(n), b) for n, b in item.bits.items() if n not in fields)
            if not arr_bits:
                return lambda m, arrs: (byte[get_fields(m)],)
            return lambda m, arrs: (
                byte[get_fields(m)] + sum([b for i, b in arr_bits if arrs[i] is not None]),
            )
        # a count: the size of the first array with that count, along its axis
        i, axis = next(
            (i, a.shape.index(item.name))
            for i, a in enumerate(self.arrays)
            if item.name in a.counts
        )
        return lambda m, arrs: (0 if (a := arrs[i]) is None else a.shape[axis],)

    def encode(self, msg: Message) -> bytes:
        """The payload of ``msg``: the fixed part, then the arrays."""
        values: list[Any] = []
        if not self.arrays:
            for op in self._ops:
                values.extend(op(msg, ()))
            return self.struct.pack(*values)
        arrs = [
            None if (v := getattr(msg, a.name)) is None else _to_wire(v, a.wire)
            for a in self.arrays
        ]
        for op in self._ops:
            values.extend(op(msg, arrs))
        return b"".join([self.struct.pack(*values), *[a.tobytes() for a in arrs if a is not None]])

    # --- decode ---------------------------------------------------------------------------

    def decode(self, buf: Any, pos: int) -> Message:
        """The message whose payload is ``buf[pos:]`` (the whole rest of ``buf``)."""
        what, size, end = self.what, self.struct.size, len(buf)
        if pos + size > end:
            raise TruncatedMessageError(f"{what}: payload too short for its {size}-byte fixed part")
        if not self.arrays and pos + size != end:
            raise MalformedMessageError(
                f"{what}: {end - pos - size} unexpected bytes after the last field"
            )
        kw = dict(zip(self._slot_names, self.struct.unpack_from(buf, pos), strict=False))
        for item in self._special:
            item.take(kw, what)
        if self.arrays:
            self._read_arrays(buf, pos + size, kw)
        return self.cls(**kw)

    def _read_arrays(self, buf: Any, pos: int, kw: dict[str, Any]) -> None:
        """Check the counts and the length, then read the arrays into ``kw``."""
        what = self.what
        counts = {c: kw.pop(c) for c in self._counts}
        shapes: list[tuple[int, ...] | None] = []
        need = 0
        for a in self.arrays:
            shape = tuple([counts[d] if isinstance(d, str) else d for d in a.shape])
            if a.optional and not self._present(a, counts, kw, shape):
                shapes.append(None)
                continue
            shapes.append(shape)
            need += a.wire.itemsize * math.prod(shape)
        if len(buf) - pos != need:
            have = ", ".join(
                "x".join(map(str, s)) + f" {a.name}"
                for a, s in zip(self.arrays, shapes, strict=False)
                if s is not None
            )
            raise MalformedMessageError(
                f"{what}: the arrays ({have or 'none sent'}) take {need} payload bytes "
                f"after the fixed part, found {len(buf) - pos}"
            )
        for a, got in zip(self.arrays, shapes, strict=False):
            if got is None:
                kw[a.name] = None
                continue
            raw = np.frombuffer(buf, dtype=a.wire, count=math.prod(got), offset=pos)
            pos += raw.nbytes
            kw[a.name] = _CONVERT[a.to](a, raw.reshape(got) if len(got) > 1 else raw, what)

    def _present(
        self, a: Array, counts: dict[str, int], kw: dict[str, Any], shape: tuple[int, ...]
    ) -> bool:
        """Whether optional array ``a`` is sent; rejects counts that contradict that."""
        sizes = [counts[c] for c in a.counts]
        if a.name in self._flagged:
            # a count of its own must be 0 without the flag (one shared with an array that
            # is always sent, like CimDelta's n, sizes that one too)
            own = [counts[c] for c in a.counts if c not in self._always_counts]
            if not kw[a.name] and any(own):
                said = ", ".join(f"{c}={counts[c]}" for c in a.counts)
                raise MalformedMessageError(f"{self.what}: {said} but the {a.name} flag is clear")
            return bool(kw[a.name])
        if any(sizes) and not all(sizes):
            raise MalformedMessageError(f"{self.what}: {a.name} shape {shape} is half empty")
        return all(sizes)


def _getter(names: tuple[str, ...]) -> Callable[[Any], tuple[Any, ...]]:
    """``obj -> tuple of its attributes names`` (``attrgetter`` unwraps a single name)."""
    if len(names) == 1:
        get = attrgetter(names[0])
        return lambda obj: (get(obj),)
    if not names:
        return lambda obj: ()
    return attrgetter(*names)


def _to_wire(v: Any, wire: np.dtype[Any]) -> NDArray[Any]:
    """Field value ``v`` (array or tuple) as an array of dtype ``wire``."""
    return v.astype(wire) if isinstance(v, np.ndarray) else np.asarray(v, dtype=wire)


def _to_int64(a: Array, raw: NDArray[Any], what: str) -> NDArray[np.int64]:
    out = raw.astype(np.int64)
    out.flags.writeable = False
    return out


def _to_bool(a: Array, raw: NDArray[Any], what: str) -> NDArray[np.bool_]:
    if raw.size and int(raw.max()) > 1:
        raise InvalidFieldError(f"{what}: {a.name} must be 0/1")
    out = raw.astype(bool)
    out.flags.writeable = False
    return out


def _as_read(a: Array, raw: NDArray[Any], what: str) -> NDArray[Any]:
    # not made read-only: it may view the caller's bytearray; the constructor copies it
    return raw


#: Array.to -> (array, its wire values, message type name) -> the field value
_CONVERT: dict[str, Callable[[Array, NDArray[Any], str], Any]] = {
    "int64": _to_int64,
    "bool": _to_bool,
    "float32": _as_read,
    "float64": _as_read,
}
