"""Field validation for the message dataclasses: ranges, dtypes and shapes of each field.

Every check raises :class:`~protocol.errors.InvalidFieldError` (or
:class:`~protocol.errors.OutOfAreaCellError` for cells outside the grid) naming the field.
Array checks return read-only arrays, copying the caller's array only when it is writeable.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.errors import InvalidFieldError, NonFiniteFieldError, OutOfAreaCellError

U16_MAX = 0xFFFF
U32_MAX = 0xFFFFFFFF
U64_MAX = 0xFFFFFFFFFFFFFFFF
#: size of a map digest, bytes
DIGEST_BYTES = 16
#: largest coarse-map side in a MapDigest
MAX_COARSE = 255
#: float32 rounding (C's round-to-nearest cast; OverflowError beyond float32), ~10x
#: faster than a numpy scalar under ``errstate`` on the world's hot decode path
_F32 = struct.Struct("<f")


def int_field(name: str, v: Any, lo: int, hi: int) -> int:
    """``v`` as an int in ``[lo, hi]`` (bools are not integers here)."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise InvalidFieldError(f"{name} must be an integer, got {v!r}")
    v = int(v)
    if not lo <= v <= hi:
        raise InvalidFieldError(f"{name}={v} is out of range [{lo}, {hi}]")
    return v


def bool_field(name: str, v: Any) -> bool:
    """``v`` as a bool; only ``bool`` and ``numpy.bool_`` are accepted."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    raise InvalidFieldError(f"{name} must be a bool, got {v!r}")


def f32_field(
    name: str, v: Any, lo: float = -math.inf, hi: float = math.inf, *, hi_open: bool = False
) -> float:
    """``v`` rounded to float32, finite and in ``[lo, hi]`` (``[lo, hi)`` with ``hi_open``)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise InvalidFieldError(f"{name} must be a number, got {v!r}")
    try:
        f = _F32.unpack(_F32.pack(float(v)))[0]
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise NonFiniteFieldError(f"{name}={v!r} is not finite (NaN/inf or beyond float32)")
    if f < lo or f > hi or (hi_open and f >= hi):
        close = ")" if hi_open else "]"
        raise InvalidFieldError(f"{name}={f!r} is out of range [{lo}, {hi}{close}")
    return f


def read_only(a: NDArray[Any]) -> NDArray[Any]:
    """``a`` itself if already read-only, else a read-only copy."""
    if a.flags.writeable:
        a = a.copy()
        a.flags.writeable = False
    return a


def int_array(
    name: str, v: ArrayLike, shape_tail: tuple[int, ...], lo: int, hi: int
) -> NDArray[np.int64]:
    """``v`` as a read-only int64 array (N, *shape_tail) with values in ``[lo, hi]``."""
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(f"{name}: not an array ({exc})") from None
    if a.size == 0:
        a = a.reshape((0, *shape_tail)).astype(np.int64)
    if a.dtype.kind == "b" or a.dtype.kind not in "iu":
        raise InvalidFieldError(f"{name} must be integers, got dtype {a.dtype}")
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise InvalidFieldError(
            f"{name} must have shape (N, {shape_tail}), got {a.shape}"
            if shape_tail
            else f"{name} must be 1-D, got shape {a.shape}"
        )
    if a.size and (int(a.min()) < lo or int(a.max()) > hi):
        raise InvalidFieldError(f"{name} has values outside [{lo}, {hi}]")
    if a.dtype != np.int64:
        a = a.astype(np.int64)
    return read_only(a)


def f32_array(name: str, v: ArrayLike, n: int, lo: float, hi: float, *,
              lo_open: bool = False) -> NDArray[np.float32]:
    """``v`` as a read-only (n,) float32 array, finite, in ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``)."""
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(f"{name}: not an array ({exc})") from None
    if a.size == 0:
        a = a.reshape(0).astype(np.float32)
    if a.dtype.kind not in "fiu" or a.dtype.kind == "b":
        raise InvalidFieldError(f"{name} must be numbers, got dtype {a.dtype}")
    if a.shape != (n,):
        raise InvalidFieldError(f"{name} must have shape ({n},), got {a.shape}")
    with np.errstate(over="ignore", invalid="ignore"):
        f = a.astype(np.float32)
    if not np.all(np.isfinite(f)):
        raise NonFiniteFieldError(f"{name} has NaN or infinite values (or beyond float32)")
    if f.size and (float(f.min()) < lo or float(f.max()) > hi
                   or (lo_open and float(f.min()) <= lo)):
        raise InvalidFieldError(f"{name} has values outside {'(' if lo_open else '['}{lo}, {hi}]")
    return read_only(f)


def bool_array(name: str, v: ArrayLike, n: int) -> NDArray[np.bool_]:
    """``v`` as a read-only (n,) bool array; integer 0/1 arrays are accepted."""
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise InvalidFieldError(f"{name}: not an array ({exc})") from None
    if a.size == 0:
        a = a.reshape(0).astype(bool)
    if a.dtype.kind == "u" or a.dtype.kind == "i":
        if a.size and (int(a.min()) < 0 or int(a.max()) > 1):
            raise InvalidFieldError(f"{name} must be 0/1")
        a = a.astype(bool)
    if a.dtype != np.bool_:
        raise InvalidFieldError(f"{name} must be booleans, got dtype {a.dtype}")
    if a.shape != (n,):
        raise InvalidFieldError(f"{name} must have shape ({n},) to match the cells, got {a.shape}")
    return read_only(a)


def digest_field(name: str, v: Any) -> bytes:
    """``v`` as exactly :data:`DIGEST_BYTES` bytes."""
    if not isinstance(v, (bytes, bytearray, memoryview)):
        raise InvalidFieldError(f"{name} must be bytes, got {type(v).__name__}")
    b = bytes(v)
    if len(b) != DIGEST_BYTES:
        raise InvalidFieldError(f"{name} must be {DIGEST_BYTES} bytes, got {len(b)}")
    return b


def check_cells(name: str, cells: NDArray[np.int64], shape: tuple[int, int]) -> None:
    """Raise :class:`OutOfAreaCellError` if a row of ``cells`` (N, 2) lies outside ``shape``."""
    if cells.size and (int(cells[:, 0].max()) >= shape[0] or int(cells[:, 1].max()) >= shape[1]):
        bad = np.argwhere((cells[:, 0] >= shape[0]) | (cells[:, 1] >= shape[1]))[0, 0]
        raise OutOfAreaCellError(
            f"{name}[{bad}] = {tuple(int(c) for c in cells[bad])} is outside the {shape} grid"
        )


def area_shape(shape: Any) -> tuple[int, int]:
    """``shape`` as a grid shape ``(nx, ny)`` of ints."""
    try:
        nx, ny = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise InvalidFieldError(f"area_shape must be (nx, ny), got {shape!r}") from None
    return nx, ny


def lr_array(name: str, v: ArrayLike, n: int) -> NDArray[np.float64]:
    """Likelihood ratios (n,) as a read-only float64 array: each > 0 and finite, or NaN
    (the receiver's sensor model)."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidFieldError(f"{name} must be an array of floats") from None
    if a.shape != (n,):
        raise InvalidFieldError(f"{name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isnan(a) | (np.isfinite(a) & (a > 0))):
        raise InvalidFieldError(f"{name} must be > 0 and finite, or NaN")
    return read_only(a)
