"""Configuration of one UAV agent (``swarm agent``): merge window, decisions, link, Zenoh.

One frozen dataclass, :class:`AgentConfig`, loaded with :func:`protocol.config.load`
(``--config FILE`` TOML table ``[agent]`` plus ``--agent-set key=value``). The
search coefficients themselves live in :class:`protocol.search.SearchConfig`.

Times are **sim seconds** unless the name says ``wall``: the merge window, the
checkpoint period and the setpoint rate follow the shared simulated clock, so they
mean the same at any ``--speedup``; waits for I/O (reconnect back-off, the short wait
for the world's observation of a reached cell) are wall time because they bound how
long a real process blocks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from protocol.config import ConfigError, doc


@dataclass(frozen=True)
class AgentConfig:
    """Knobs of the agent core (:mod:`autonomy.agent.core`) and its process
    (:mod:`autonomy.agent.process`, :mod:`autonomy.agent.link`, :mod:`autonomy.agent.trigger`)."""

    # --- CIM merge (autonomy.agent.core.MergedCIM)
    window_steps: int = field(
        default=2,
        metadata=doc(
            "late-observation window: step j is finalized once the clock passes "
            "(j + 1 + window_steps) * step_s",
            "steps",
            lo=0,
            hi=100,
        ),
    )
    resend_steps: int = field(
        default=2,
        metadata=doc("own looks are re-sent with the deltas of this many later steps (within "
                     "the late-observation window; a lost delta is repaired by the next, and "
                     "anti-entropy repairs the rest)", "steps", lo=0, hi=100),
    )
    checkpoint_steps: int = field(
        default=10,
        metadata=doc("keep (and publish the digest of) the finalized map every this many steps",
                     "steps", lo=1),
    )
    keep_checkpoints: int = field(
        default=4, metadata=doc("finalized-map checkpoints kept in memory", "", lo=1, hi=1000)
    )
    future_steps: int = field(
        default=2,
        metadata=doc(
            "observations stamped more than this many steps ahead of the agent's clock "
            "are rejected (step range check)",
            "steps",
            lo=0,
        ),
    )
    # --- detector input (autonomy.agent.detector)
    sensor_ids: tuple[int, ...] = field(
        default=(),
        metadata=doc("sensor ids whose DetectorReadings are accepted; empty: any", ""),
    )
    detect_future_s: float = field(
        default=2.0,
        metadata=doc("a DetectorReading stamped this far ahead of the agent's clock is still "
                     "taken (clocks differ a little); later is refused as 'future'", "s",
                     lo=0.0, hi=3600.0),
    )
    # --- decisions
    pass_radius_cells: float = field(
        default=0.45,
        metadata=doc("a vehicle that passes the target centre closer than this without "
                     "entering the acceptance radius reaches it at its closest approach (a "
                     "near miss is a decision, not a vehicle circling its target for ever; "
                     "the world takes no reading then, so the agent decides without one)",
                     "cells", lo=0.0, hi=0.5),
    )
    obs_wait_wall_s: float = field(
        default=0.05,
        metadata=doc("at a decision, wait at most this long for the world's observation "
                     "of the reached cell", "s (wall)", lo=0.0, hi=5.0),
    )
    peer_plan_max_age_steps: int = field(
        default=3,
        metadata=doc("a peer plan older than this many steps no longer counts", "steps", lo=0),
    )
    alt_m: float = field(
        default=120.0,
        metadata=doc("setpoint altitude above home (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)", "m",
                     lo=5.0, hi=10000.0),
    )
    setpoint_rate_hz: float = field(
        default=1.0,
        metadata=doc("re-send rate of a copter's SET_POSITION_TARGET_GLOBAL_INT (a message "
                     "with no ACK: a lost one is repaired by the next)", "Hz (sim)", lo=0.1,
                     hi=50.0),
    )
    setpoint_max_rate_wall_hz: float = field(
        default=50.0,
        metadata=doc("cap on the re-send rate in wall time (high speedups)", "Hz (wall)",
                     lo=1.0, hi=1000.0),
    )
    ack_timeout_wall_s: float = field(
        default=0.5,
        metadata=doc("a command (DO_REPOSITION, DO_CHANGE_SPEED) with no COMMAND_ACK after "
                     "this long is sent again (MAVSDK's 0.5 s)", "s (wall)", lo=0.01,
                     hi=10.0),
    )
    ack_retries: int = field(
        default=3, metadata=doc("re-sends of a command whose ACK is missing", "", lo=0, hi=20)
    )
    airborne_alt_m: float = field(
        default=5.0,
        metadata=doc("the agent commands its vehicle only once it is this high above home "
                     "(GLOBAL_POSITION_INT.relative_alt): a copter in GUIDED on the ground "
                     "takes off only with MAV_CMD_NAV_TAKEOFF, and a setpoint sent before it "
                     "would spoil the take-off", "m", lo=0.0, hi=1000.0),
    )
    params_timeout_wall_s: float = field(
        default=5.0,
        metadata=doc("at each new link, wait this long for the vehicle's parameters (speed "
                     "limits, WP_RADIUS, WP_LOITER_RAD) before commanding without them",
                     "s (wall)", lo=0.0, hi=120.0),
    )
    pace_legs: bool = field(
        default=True,
        metadata=doc("command the vehicle's speed (MAV_CMD_DO_CHANGE_SPEED) so that every "
                     "leg, straight (1 cell) or diagonal (sqrt 2 cells), takes one decision "
                     "step, as in the paper's model and the fast simulation; false: fly every "
                     "leg at the vehicle's own cruise speed (diagonals take sqrt 2 steps)", ""),
    )
    pace_speed_max_mps: float = field(
        default=60.0,
        metadata=doc("fastest paced leg speed; a leg that would need more is flown at this "
                     "speed and takes longer than a step", "m/s", lo=1.0, hi=100.0),
    )
    position_rate_hz: float = field(
        default=4.0,
        metadata=doc("GLOBAL_POSITION_INT rate the agent asks its vehicle for on each new link "
                     "and after a reboot (MAV_CMD_SET_MESSAGE_INTERVAL), on the vehicle's own "
                     "clock", "Hz", lo=0.1, hi=50.0),
    )
    position_silence_wall_s: float = field(
        default=5.0,
        metadata=doc("no position for this long while the link is up: ask for the streams "
                     "again", "s (wall)", lo=0.5, hi=600.0),
    )
    fence_poll_wall_s: float = field(
        default=10.0,
        metadata=doc("the fallback for a fence change the vehicle's announcement (PARAM_VALUE "
                     "FENCE_TOTAL, or MISSION_CURRENT's fence_id) missed: the fence is "
                     "downloaded again this long after the last download started, and handed "
                     "on when its content changed; 0: never", "s (wall)", lo=0.0, hi=86400.0),
    )
    quiet_streams: bool = field(
        default=True,
        metadata=doc("on each new link, also ask the vehicle (MAV_CMD_SET_MESSAGE_INTERVAL, -1) "
                     "to stop the telemetry streams the agent does not read (ATTITUDE, "
                     "VFR_HUD, SYS_STATUS, GPS_RAW_INT, SYSTEM_TIME, EXTENDED_SYS_STATE, "
                     "HOME_POSITION, BATTERY_STATUS) on its link", ""),
    )
    # --- reactive separation (autonomy.agent.avoid)
    avoid_lookahead_steps: float = field(
        default=2.0,
        metadata=doc("how far ahead the reactive layer predicts the paths (and how long a "
                     "climb is held after the last predicted conflict)", "steps", lo=0.1,
                     hi=20.0),
    )
    # --- link and processes
    heartbeat_hz: float = field(
        default=1.0, metadata=doc("companion HEARTBEAT rate", "Hz (wall)", lo=0.1, hi=10.0)
    )
    join_wait_wall_s: float = field(
        default=3.0,
        metadata=doc("at start, wait at most this long for the peers' history (a rejoin "
                     "takes the swarm's map; autonomy.agent.repair)", "s (wall)", lo=0.0,
                     hi=60.0),
    )
    state_hz: float = field(
        default=2.0, metadata=doc("AgentState publish rate between decisions, at most",
                                  "Hz (wall)", lo=0.1, hi=50.0)
    )
    state_min_steps: float = field(
        default=1.0,
        metadata=doc("between decisions an AgentState also waits this many decision steps "
                     "of sim time since the last one (every decision and every status change "
                     "send one at once): the state traffic per step stays bounded at a low "
                     "speedup", "steps", lo=0.0, hi=100.0),
    )
    digest_map_blocks: int = field(
        default=40,
        metadata=doc("the digest's map for viewers: block means on at most this many blocks "
                     "a side, sent by one agent per checkpoint in turn (the one with "
                     "uav = checkpoint index mod n_uavs); 0: no map", "", lo=0, hi=255),
    )
    reconnect_min_wall_s: float = field(
        default=0.2, metadata=doc("first vehicle-link reconnect back-off", "s (wall)", lo=0.01)
    )
    reconnect_max_wall_s: float = field(
        default=2.0, metadata=doc("longest vehicle-link reconnect back-off", "s (wall)", lo=0.01)
    )
    link_timeout_wall_s: float = field(
        default=3.0,
        metadata=doc("no HEARTBEAT from the vehicle for this long = link lost", "s (wall)",
                     lo=0.1),
    )

    def check(self) -> None:
        """Cross-field checks (called by :func:`protocol.config.load`)."""
        if self.reconnect_max_wall_s < self.reconnect_min_wall_s:
            raise ConfigError(
                f"reconnect_max_wall_s: {self.reconnect_max_wall_s} < reconnect_min_wall_s "
                f"({self.reconnect_min_wall_s})"
            )
