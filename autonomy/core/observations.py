"""Sensor looks as the CIM folds them: :class:`Observations`, one array per field.

Pure data: a look is a step, a UAV, a cell, whether it detected, and optionally the
reading's own likelihood ratio. :meth:`Observations.canonical` gives the one order in
which every agent folds a step's looks, so that sums over them are bit-exact.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonomy.core.kernels import in_look_order
from autonomy.errors import ObservationError

_FIELDS = ("step", "uav", "ix", "iy", "detected")


@dataclass(frozen=True)
class Observations:
    """Sensor looks, each at one cell, stamped with the decision step. All arrays shape (K,).

    ``step``: decision step of the look; ``uav``: id of the looking UAV; ``ix``, ``iy``: the
    cell; ``detected``: the sensor reported a target there. ``lr`` (optional): the
    likelihood ratio of each look's outcome, P(outcome | a target in the cell) /
    P(outcome | none), from a reading that states its own confidence
    (:class:`protocol.messages.DetectorReading`); NaN, or ``lr`` None, means the map's
    sensor model: ``p_d / p_f`` for a detection, ``(1 - p_d) / (1 - p_f)`` for a miss.
    """

    step: NDArray[np.int64]
    uav: NDArray[np.int64]
    ix: NDArray[np.int64]
    iy: NDArray[np.int64]
    detected: NDArray[np.bool_]
    lr: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        given = [getattr(self, f) for f in _FIELDS]
        if self.lr is None and all(type(a) is np.ndarray for a in given):
            a0 = given[0]
            if (a0.ndim == 1 and all(a.shape == a0.shape for a in given)
                    and all(a.dtype == np.int64 for a in given[:4])
                    and given[4].dtype == np.bool_):
                return  # already what the checks below would make of them
        arrs = [np.asarray(a) for a in given]
        shapes = {a.shape for a in arrs}
        if len(shapes) != 1 or arrs[0].ndim != 1:
            raise ObservationError(f"observation arrays must share one (K,) shape, got {shapes}")
        for f, a in zip(_FIELDS, arrs, strict=True):
            if f == "detected":
                if a.dtype != np.bool_:
                    raise ObservationError(f"detected must be bool, got {a.dtype}")
                conv = a
            else:
                if a.size and not np.issubdtype(a.dtype, np.integer):
                    raise ObservationError(f"{f} must be integers, got {a.dtype}")
                conv = a.astype(np.int64, copy=False)
            object.__setattr__(self, f, conv)
        if self.lr is not None:
            lr = np.asarray(self.lr, dtype=np.float64)
            if lr.shape != arrs[0].shape:
                raise ObservationError(f"lr must have shape {arrs[0].shape}, got {lr.shape}")
            ok = np.isnan(lr) | (np.isfinite(lr) & (lr > 0))
            if not np.all(ok):
                raise ObservationError("lr must be > 0 and finite (NaN: the sensor model)")
            object.__setattr__(self, "lr", lr)

    def select(self, mask: NDArray[np.bool_] | NDArray[np.int64]) -> Observations:
        """The looks picked by a boolean mask or an index array (``lr`` kept)."""
        return Observations(step=self.step[mask], uav=self.uav[mask], ix=self.ix[mask],
                            iy=self.iy[mask], detected=self.detected[mask],
                            lr=None if self.lr is None else self.lr[mask])

    def __len__(self) -> int:
        return int(self.ix.shape[0])

    @staticmethod
    def empty() -> Observations:
        z = np.zeros(0, dtype=np.int64)
        return Observations(z, z.copy(), z.copy(), z.copy(), np.zeros(0, dtype=np.bool_))

    @staticmethod
    def concat(parts: Sequence[Observations]) -> Observations:
        if not parts:
            return Observations.empty()
        if len(parts) == 1:  # immutable: the one part is its own concatenation
            return parts[0]
        lr = None
        if any(o.lr is not None for o in parts):
            lr = np.concatenate([o.lr if o.lr is not None else np.full(len(o), np.nan)
                                 for o in parts])
        return Observations(
            step=np.concatenate([o.step for o in parts]),
            uav=np.concatenate([o.uav for o in parts]),
            ix=np.concatenate([o.ix for o in parts]),
            iy=np.concatenate([o.iy for o in parts]),
            detected=np.concatenate([o.detected for o in parts]),
            lr=lr,
        )

    def canonical(self) -> Observations:
        """Sorted by ``(step, uav, ix, iy, detected, lr)``: the order of arrival never
        matters (sums over a cell's looks then run in one order, so they are bit-exact)."""
        if self.lr is None:
            if in_look_order(self.step, self.uav, self.ix, self.iy, self.detected):
                return self  # already in order (immutable): the usual case, one compiled pass
            order = np.lexsort((self.detected, self.iy, self.ix, self.uav, self.step))
        else:
            order = np.lexsort((self.lr, self.detected, self.iy, self.ix, self.uav, self.step))
        if np.array_equal(order, np.arange(order.shape[0])):  # already in order (immutable)
            return self
        return self.select(order)
