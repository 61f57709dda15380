"""JSON result files written atomically and read back leniently.

Every process writes its results (``agent<I>.json``, ``world.json``, ``report.json``,
``summary.json``) with :func:`write_json`: into a temporary file beside the target, then
renamed over it, so a reader (the launcher, a ground-station tool) never sees half a
file, even when the writer is killed mid-write. numpy scalars and arrays are written as
plain numbers and lists; anything else JSON does not know is written as its ``str``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np


def _default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set, frozenset)):
        return list(o)
    return str(o)


def dumps(data: Any, *, indent: int | None = 1) -> str:
    """``data`` as JSON text (numpy-aware, see the module docstring), newline-terminated."""
    return json.dumps(data, indent=indent, default=_default) + "\n"


def write_json(path: str | Path, data: Mapping[str, Any] | list[Any], *,
               indent: int | None = 1) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + rename); returns the path.

    The parent directory is created if needed. Raises ``OSError`` if it cannot be written.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(dumps(data, indent=indent), encoding="utf-8")
    os.replace(tmp, p)
    return p


def read_json(path: str | Path) -> dict[str, Any] | None:
    """The JSON object in ``path``; None if the file is missing, unreadable or not an object."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
