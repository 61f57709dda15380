"""The agent's typed tally and its flat JSON form (the names agent<I>.json has always had)."""

from __future__ import annotations

import dataclasses

from autonomy.agent.counters import AgentCounters, Rejections, declared

#: names read from agent<I>.json's counters by the launcher's report, the tests and README
READ_BY_OTHERS = ("decisions", "setpoints", "msgs_sent", "msgs_received", "speed_commands",
                  "speed_refused", "pass_reached", "commands_refused", "ack_retries",
                  "ack_lost", "connects", "link_losses", "streams_quieted", "own_obs",
                  "detector_readings", "rejoined", "history_looks_new", "digest_mismatches",
                  "refinalized")


def test_every_count_has_one_flat_name() -> None:
    c = AgentCounters()
    names = [f.name for g in dataclasses.fields(c) if dataclasses.is_dataclass(
        group := getattr(c, g.name)) for f in dataclasses.fields(group)
        if f.name != "refused"]
    assert len(names) == len(set(names))  # no two groups share a name
    flat = c.as_dict()
    assert set(flat) == set(names) and not any(flat.values())
    assert set(READ_BY_OTHERS) <= set(flat)


def test_counts_and_refusals_appear_under_their_names() -> None:
    c = AgentCounters()
    c.loop.decisions += 3
    c.action.setpoints += 7
    c.acks.refused[178] = 2
    flat = c.as_dict()
    assert flat["decisions"] == 3 and flat["setpoints"] == 7 and flat["refused_178"] == 2
    assert "rejected" not in flat and "refused" not in flat


def test_rejections_count_per_reason() -> None:
    r = Rejections()
    for reason in ("key", "detect_nan", "obs_step", "TruncatedMessageError", "key"):
        assert declared(reason)
        r.add(reason, "why")
    assert r.as_dict() == {"key": 2, "detect_nan": 1, "obs_step": 1,
                           "TruncatedMessageError": 1}
    assert r.total == 5
    assert not declared("anything")
