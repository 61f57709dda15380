"""Message schemas and their binary codec: every byte swarm-search sends over Zenoh.

``encode(msg) -> bytes`` and ``decode(data) -> msg`` for every message type;
``decode(encode(m)) == m`` for every valid ``m``. The package is cut into

* :mod:`~protocol.messages.base`: type codes, enums and the messages' common base;
* :mod:`~protocol.messages.schema`: the frozen message dataclasses with their validation;
* :mod:`~protocol.messages.detection`: :class:`DetectorReading`, the detector input;
* :mod:`~protocol.messages.area_msg`: :class:`SearchAreaMsg`, an operator's search area;
* :mod:`~protocol.messages.targets_msg`: :class:`TargetReport`, the confirmed targets;
* :mod:`~protocol.messages.fields`: the field checks the dataclasses run when built;
* :mod:`~protocol.messages.layout`: the declarative payload layout and its generic walk;
* :mod:`~protocol.messages.codec`: the wire format (specified in its docstring), the
  registry of layouts, :func:`encode`, :func:`decode`, :func:`decode_header`;
* :mod:`~protocol.messages.digest`: :func:`map_digest` and :func:`coarse_map`.

Import from here (``from protocol.messages import encode, CimDelta``), not from the parts.
"""

from __future__ import annotations

from protocol.messages.codec import (
    HEADER,
    HEADER_BYTES,
    MAGIC,
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    Header,
    decode,
    decode_header,
    encode,
    encode_zipped,
)
from protocol.messages.detection import no_detections, reading_from_json
from protocol.messages.digest import coarse_map, map_digest
from protocol.messages.fields import DIGEST_BYTES, MAX_COARSE
from protocol.messages.schema import (
    AgentState,
    AgentStatus,
    CimDelta,
    ClockHold,
    ClockTick,
    DetectorReading,
    HoldReason,
    MapDigest,
    Message,
    MsgType,
    ObsHistory,
    PlanMsg,
    SearchAreaMsg,
    TargetReport,
    TruthTargets,
    VehicleTruth,
    plan_cells,
)

__all__ = [
    "DIGEST_BYTES",
    "HEADER",
    "HEADER_BYTES",
    "MAGIC",
    "MAX_COARSE",
    "MAX_MESSAGE_BYTES",
    "SCHEMA_VERSION",
    "AgentState",
    "AgentStatus",
    "CimDelta",
    "ClockHold",
    "ClockTick",
    "DetectorReading",
    "Header",
    "HoldReason",
    "MapDigest",
    "Message",
    "MsgType",
    "ObsHistory",
    "PlanMsg",
    "SearchAreaMsg",
    "TargetReport",
    "TruthTargets",
    "VehicleTruth",
    "coarse_map",
    "decode",
    "decode_header",
    "encode",
    "encode_zipped",
    "map_digest",
    "no_detections",
    "reading_from_json",
    "plan_cells",
]
