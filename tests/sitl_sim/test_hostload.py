"""The host CPU shares of a run, from /proc/stat's counters."""

from __future__ import annotations

from pathlib import Path

from sitl_sim.hostload import cpu_share, parse_cpu_line, read_cpu_times


def test_shares_of_two_samples() -> None:
    a = parse_cpu_line("cpu  100 0 50 800 10 0 5 35 0 0")
    b = parse_cpu_line("cpu  160 0 70 880 10 0 5 75 0 0")
    # 200 ticks between them: busy 80, idle 80, steal 40
    assert cpu_share(a, b) == {"busy_pct": 40.0, "idle_pct": 40.0, "steal_pct": 20.0}


def test_not_a_cpu_line_or_no_proc_gives_none(tmp_path: Path) -> None:
    assert parse_cpu_line("cpu0 1 2 3 4 5 6 7 8") is None
    assert parse_cpu_line("cpu  1 2 x 4 5 6 7 8") is None
    assert parse_cpu_line("intr 1 2") is None
    assert read_cpu_times(tmp_path / "missing") is None
    a = parse_cpu_line("cpu  1 2 3 4 5 6 7 8")
    assert cpu_share(None, a) is None
    assert cpu_share(a, a) is None  # no time between the samples


def test_this_host_has_counters() -> None:
    t = read_cpu_times()
    if Path("/proc/stat").exists():
        assert t is not None and t.total > 0


def test_the_calibration_kernel_is_a_positive_best_of_runs() -> None:
    from sitl_sim.hostload import calibration_ms

    a = calibration_ms(repeats=2)
    assert 0.0 < a < 10_000.0


def test_a_proc_stat_line_gives_pid_group_and_cpu_ticks() -> None:
    from sitl_sim.hostload import parse_proc_stat

    # the name may hold spaces and parentheses: fields count after the last ')'
    line = "4242 (py (x) y) S 1 4200 4200 0 -1 4194560 10 0 0 0 70 30 0 0 20 0 1 0 5 6 7"
    assert parse_proc_stat(line) == (4242, 4200, 100)
    assert parse_proc_stat("garbage") is None
    assert parse_proc_stat("1 (a) S 1") is None


def test_group_cpu_counts_the_live_processes_of_each_group(tmp_path: Path) -> None:
    from sitl_sim.hostload import CLOCK_TICKS, group_cpu_s

    for pid, pgrp, ticks in ((10, 10, 200), (11, 10, 100), (20, 20, 50), (30, 99, 7)):
        d = tmp_path / str(pid)
        d.mkdir()
        (d / "stat").write_text(f"{pid} (p) S 1 {pgrp} {pgrp} 0 -1 0 0 0 0 0 {ticks} 0 0 0")
    (tmp_path / "self").mkdir()
    got = group_cpu_s([10, 20, 21], proc=tmp_path)
    assert got == {10: 300 / CLOCK_TICKS, 20: 50 / CLOCK_TICKS, 21: 0.0}
    assert group_cpu_s([], proc=tmp_path) == {}
    assert group_cpu_s([1], proc=tmp_path / "missing") == {1: 0.0}
