"""Map summaries sent in messages: the 16-byte map digest and the coarse block-mean map."""

from __future__ import annotations

import hashlib
import struct

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocol.errors import InvalidFieldError
from protocol.messages.fields import DIGEST_BYTES, MAX_COARSE


def map_digest(p: ArrayLike, *, decimals: int | None = None) -> bytes:
    """16-byte BLAKE2b digest of a map ``p`` (nx, ny): equal maps give equal digests.

    The digest covers the shape and the float64 little-endian C-order values; with
    ``decimals`` the values are rounded first, so maps equal to that precision agree.
    """
    a = np.asarray(p, dtype="<f8")
    if decimals is not None:
        a = np.round(a, decimals) + 0.0  # + 0.0 folds -0.0 into 0.0
    h = hashlib.blake2b(digest_size=DIGEST_BYTES)
    h.update(struct.pack("<B", a.ndim) + struct.pack(f"<{a.ndim}Q", *a.shape))
    h.update(np.ascontiguousarray(a).tobytes())
    return h.digest()


def coarse_map(p: ArrayLike, blocks: tuple[int, int]) -> NDArray[np.float32]:
    """Block means of map ``p`` (nx, ny) on a ``blocks = (bx, by)`` grid -> (bx, by) float32.

    Cell ``ix`` falls in block ``ix * bx // nx`` (blocks differ by at most one cell).
    """
    a = np.asarray(p, dtype=np.float64)
    bx, by = blocks
    if (
        a.ndim != 2
        or not (1 <= bx <= min(a.shape[0], MAX_COARSE))
        or not (1 <= by <= min(a.shape[1], MAX_COARSE))
    ):
        raise InvalidFieldError(f"cannot make {blocks} blocks of a map of shape {a.shape}")
    gx = np.arange(a.shape[0]) * bx // a.shape[0]
    gy = np.arange(a.shape[1]) * by // a.shape[1]
    sums = np.zeros((bx, by))
    np.add.at(sums, (gx[:, None], gy[None, :]), a)
    counts = np.bincount(gx, minlength=bx)[:, None] * np.bincount(gy, minlength=by)[None, :]
    return (sums / counts).astype(np.float32)
