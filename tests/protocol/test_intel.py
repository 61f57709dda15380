"""The intelligence report's file format: round trip, and every bad field named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from protocol.errors import ConfigError
from protocol.intel import IntelReport, read_intel_file


def test_a_report_round_trips_through_its_json_file(tmp_path: Path) -> None:
    r = IntelReport.of(np.array([[1.23456, 2.0], [3.0, 4.0]]), 2000.0, 1800.0,
                       origin=(-35.0, 149.0, 584.0), seed=3)
    r.write_json(tmp_path / "intel.json")
    back = read_intel_file(tmp_path / "intel.json")
    assert back == r and back.report_xy_m.tolist() == [[1.235, 2.0], [3.0, 4.0]]
    assert IntelReport.from_dict({"report_xy_m": [], "sigma_m": 1, "age_s": 0}).report_xy_m.shape \
        == (0, 2)


@pytest.mark.parametrize("data, field", [
    ({"sigma_m": 1.0, "age_s": 1.0}, "report_xy_m"),
    ({"report_xy_m": [[1, 2, 3]], "sigma_m": 1.0, "age_s": 1.0}, "report_xy_m"),
    ({"report_xy_m": [["a", 2]], "sigma_m": 1.0, "age_s": 1.0}, "report_xy_m"),
    ({"report_xy_m": [[float("nan"), 2]], "sigma_m": 1.0, "age_s": 1.0}, "report_xy_m"),
    ({"report_xy_m": [[1, 2]], "sigma_m": -1.0, "age_s": 1.0}, "sigma_m"),
    ({"report_xy_m": [[1, 2]], "sigma_m": 1.0}, "age_s"),
    ({"report_xy_m": [[1, 2]], "sigma_m": 1.0, "age_s": 1.0, "origin": {"lat0_deg": 1}},
     "origin"),
    ({"report_xy_m": [[1, 2]], "sigma_m": 1.0, "age_s": 1.0, "seed": 1.5}, "seed"),
    ({"report_xy_m": [[1, 2]], "sigma_m": 1.0, "age_s": 1.0, "colour": "red"}, "colour"),
])
def test_a_bad_report_names_the_field(data: dict, field: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError, match=field):
        IntelReport.from_dict(data)


def test_unreadable_files_are_config_errors(tmp_path: Path) -> None:
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ConfigError, match="expected a table"):
        read_intel_file(tmp_path / "list.json")
    with pytest.raises(ConfigError, match="intel file"):
        read_intel_file(tmp_path / "missing.json")
