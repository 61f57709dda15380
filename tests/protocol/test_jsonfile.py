"""Atomic JSON result files: numpy values written as numbers, bad files read as None."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from protocol.jsonfile import read_json, write_json


def test_write_is_atomic_numpy_aware_and_creates_the_directory(tmp_path: Path) -> None:
    p = write_json(tmp_path / "a" / "r.json", {"n": np.int64(3), "x": np.float32(0.5),
                                                 "v": np.arange(3), "t": (1, 2), "b": np.bool_(1),
                                                 "other": Path("/x")})
    assert json.loads(p.read_text()) == {"n": 3, "x": 0.5, "v": [0, 1, 2], "t": [1, 2],
                                         "b": True, "other": "/x"}
    assert p.read_text().endswith("\n")
    assert [q.name for q in p.parent.iterdir()] == ["r.json"]  # no temporary file left


def test_read_json_is_none_for_missing_broken_or_non_object_files(tmp_path: Path) -> None:
    assert read_json(tmp_path / "missing.json") is None
    (tmp_path / "broken.json").write_text("{not json")
    assert read_json(tmp_path / "broken.json") is None
    (tmp_path / "list.json").write_text("[1, 2]")
    assert read_json(tmp_path / "list.json") is None
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    assert read_json(tmp_path / "bin.json") is None
    write_json(tmp_path / "ok.json", {"a": 1})
    assert read_json(tmp_path / "ok.json") == {"a": 1}
