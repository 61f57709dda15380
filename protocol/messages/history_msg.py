"""The swarm's observation history on the wire: :class:`ObsHistory`, a peer's answer.

An agent's queryable ``hist/<uav>`` (:meth:`protocol.keys.KeySpace.hist`) answers a query
for steps ``[from, to)`` (:func:`protocol.keys.hist_params`) with every look it holds of
those steps, of every UAV: the ones folded into its finalized map and the ones still in
its log. A restarting agent asks for all of them; after two agents' map digests differ,
each asks the other (anti-entropy, :mod:`autonomy.agent.repair`). An answer may cover less
than was asked (``to_step`` says up to where): the asker asks again from there. Byte
layout: :mod:`protocol.messages.codec`, type 13; sent zlib-compressed (type 14).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from protocol.errors import InvalidFieldError
from protocol.keys import UAV_ID_MAX
from protocol.messages.base import MessageBase, MsgType
from protocol.messages.fields import (
    U16_MAX,
    U32_MAX,
    bool_array,
    check_cells,
    int_array,
    int_field,
    lr_array,
)

#: most looks in one answer (the asker pages on with ``to_step``)
MAX_LOOKS = 40_000


@dataclass(frozen=True, eq=False)
class ObsHistory(MessageBase):
    """Agent -> the asker (a query reply on ``hist/<uav>``): looks of steps
    ``[from_step, to_step)`` held by agent ``uav``, whose map was finalized to
    ``finalized_step``.

    Look ``k``: UAV ``uavs[k]`` (N,) looked at cell ``cells[k]`` (N, 2) in step
    ``obs_steps[k]`` (N,) and saw ``detected[k]`` (N,); ``lr`` (N,) float64, optional, its
    likelihood ratio (NaN: the receiver's sensor model), as in ``CimDelta``.
    """

    TYPE: ClassVar[MsgType] = MsgType.OBS_HISTORY
    uav: int
    from_step: int
    to_step: int
    finalized_step: int
    uavs: NDArray[np.int64]
    obs_steps: NDArray[np.int64]
    cells: NDArray[np.int64]
    detected: NDArray[np.bool_]
    lr: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "uav", int_field("uav", self.uav, 0, UAV_ID_MAX))
        s(self, "from_step", int_field("from_step", self.from_step, 0, U32_MAX))
        s(self, "to_step", int_field("to_step", self.to_step, self.from_step, U32_MAX))
        s(self, "finalized_step", int_field("finalized_step", self.finalized_step, 0, U32_MAX))
        cells = int_array("cells", self.cells, (2,), 0, U16_MAX)
        n = len(cells)
        if n > MAX_LOOKS:
            raise InvalidFieldError(f"{n} looks is more than MAX_LOOKS={MAX_LOOKS}")
        s(self, "cells", cells)
        uavs = int_array("uavs", self.uavs, (), 0, UAV_ID_MAX)
        hi = max(self.from_step, self.to_step - 1)
        steps = int_array("obs_steps", self.obs_steps, (), self.from_step, hi)
        for name, a in (("uavs", uavs), ("obs_steps", steps)):
            if a.shape != (n,):
                raise InvalidFieldError(f"{name} must have shape ({n},), got {a.shape}")
        s(self, "uavs", uavs)
        s(self, "obs_steps", steps)
        s(self, "detected", bool_array("detected", self.detected, n))
        if self.lr is not None:
            s(self, "lr", lr_array("lr", self.lr, n))

    def check_area(self, shape: tuple[int, int]) -> None:
        check_cells("cells", self.cells, shape)
