"""``swarm agent``: the flags, the options and configs built from them, signals and the run.

One UAV agent process (the companion computer of one vehicle):
:class:`autonomy.agent.process.AgentProcess` around :class:`autonomy.agent.core.AgentCore`,
talking MAVLink to its vehicle (:mod:`autonomy.agent.link`, default the vehicle's
companion port ``tcp:127.0.0.1:5762+10*I``) and Zenoh to the swarm
(:mod:`autonomy.agent.bus`), on the clock of ``--clock`` (:mod:`autonomy.agent.clock`).

:func:`options_from_args` turns the flags into an :class:`~autonomy.agent.options.AgentOptions`;
:func:`build_process` loads what they name -- the mission
(:func:`protocol.mission.resolve_mission`: scenario, search config, the acceptance radius,
the intelligence report, the search area), the agent's own config, the signing key -- and
builds the process.

:func:`run` prints ``{"ready": true, "uav", "mavlink", "start"}`` once the agent has joined
Zenoh (the launcher and the tests wait for it). After ``--steps`` decisions the agent says
so by STATUSTEXT and stops commanding; without ``--keep-merging`` it then exits, with it it
keeps merging (and publishing its own late observations) until SIGTERM, so that every
agent of a swarm finalizes the same steps from the same observations (``swarm sitl`` stops
the agents once the shared clock has passed a common checkpoint, see
:meth:`sitl_sim.launch.run.SitlRun.drain_target_s`). On SIGTERM/SIGINT it closes the Zenoh
session, writes ``--out DIR/agent<I>.json`` and ``agent<I>_cim.npz``
(:mod:`autonomy.agent.report`) and prints ``{"stopped": true, "decisions", "setpoints",
"decision_to_setpoint_ms"}``. Exit codes: 0 ok, 1 runtime failure, 2 bad configuration.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from autonomy.agent import gc_policy
from autonomy.agent.config import AgentConfig
from autonomy.agent.options import AgentOptions, default_mavlink_url
from autonomy.agent.process import AgentProcess
from autonomy.core.stats import percentiles
from autonomy.errors import AutonomyError
from protocol import mavlink as pm
from protocol.clock import add_clock_argument, clock_start_from_args
from protocol.config import ConfigError, add_set_argument, load, read_toml, set_overrides
from protocol.errors import ProtocolError
from protocol.mission import Mission, resolve_mission, split_agent_set
from protocol.zenoh_cfg import add_zenoh_arguments, zenoh_config_from_args

log = logging.getLogger("swarm.agent")

HELP = "run one UAV agent (companion computer): CIM merge + DMPC, MAVLink + Zenoh"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--instance", "-I", type=int, required=True, help="vehicle instance I (UAV id I, sysid I+1)")
    a("--mavlink", help="vehicle connection (MAVProxy style; default tcp:127.0.0.1:<5762+10I>)")
    a("--scenario", default="paper",
      help="paper | small | copter | FILE.toml (a scenario or mission file)")
    add_set_argument(parser, "scenario")
    a("--intel", help="intelligence report JSON (protocol.intel; swarm world writes one); "
      "default: the mission file's [intel], else a uniform prior")
    a("--seed", type=int, default=0, help="recorded in the report (the agent draws nothing)")
    a("--out", help="directory for agent<I>.json and agent<I>_cim.npz")
    a("--steps", type=int, default=0, help="exit after N decisions (0: run until SIGTERM)")
    add_set_argument(parser, "search")
    a("--config", help="TOML file with an [agent] table (AgentConfig)")
    add_set_argument(parser, "agent")
    add_clock_argument(parser, default="system", local="the vehicle's time_boot_ms (a "
                       "standalone vehicle and agent)")
    a("--keep-merging", action="store_true",
      help="after --steps decisions stop commanding but keep merging (and sharing) "
           "observations until SIGTERM, so every agent finalizes the same steps (swarm sitl)")
    a("--signing-key", help="MAVLink 2 signing key file")
    add_zenoh_arguments(parser)


def _path(text: str | None) -> Path | None:
    return Path(text) if text else None


def options_from_args(args: argparse.Namespace) -> AgentOptions:
    """The typed options of :func:`add_arguments`' flags; raises ``ConfigError`` naming the
    field of a bad value."""
    instance = int(args.instance)
    return AgentOptions(
        instance=instance,
        mavlink_url=args.mavlink or default_mavlink_url(instance),
        scenario=str(args.scenario),
        intel_path=_path(args.intel),
        seed=int(args.seed),
        out_dir=_path(args.out),
        steps=int(args.steps),
        keep_merging=bool(args.keep_merging),
        clock=str(args.clock),
        mission_start_unix_s=clock_start_from_args(args),
        signing_key_path=_path(args.signing_key),
        config_path=_path(args.config),
        scenario_set=set_overrides(args, "scenario"),
        search_set=set_overrides(args, "search"),
        agent_set=set_overrides(args, "agent"),
        mission=str(args.mission),
        zenoh=zenoh_config_from_args(args),
    )


def load_configs(opts: AgentOptions) -> tuple[Mission, AgentConfig]:
    """The mission (:func:`protocol.mission.resolve_mission` of ``--scenario``, its
    ``--scenario-set``/``--search-set``/``--agent-set`` overrides and ``--intel``) and the
    agent's own config (``--config`` ``[agent]``, then ``--agent-set``); ``ConfigError``
    naming the field."""
    base = read_toml(opts.config_path).get("agent", {}) if opts.config_path else {}
    area_base, own_base = split_agent_set(base)
    area_over, own_over = split_agent_set(opts.agent_set)
    mission = resolve_mission(opts.scenario, scenario_set=opts.scenario_set,
                              search_set=opts.search_set,
                              agent_set={**area_base, **area_over},
                              intel_file=opts.intel_path)
    return mission, load(AgentConfig, own_base, own_over)


def build_process(opts: AgentOptions) -> AgentProcess:
    """Load what ``opts`` names and build the process (raises on a bad configuration)."""
    mission, cfg = load_configs(opts)
    key = pm.load_signing_key(opts.signing_key_path) if opts.signing_key_path else None
    return AgentProcess(opts, mission, cfg, signing_key=key)


def run(args: argparse.Namespace) -> int:
    try:
        proc = build_process(options_from_args(args))
    except (ConfigError, ProtocolError, AutonomyError) as exc:
        print(f"swarm agent: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # scenario errors etc.
        print(f"swarm agent: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2

    def _stop(_sig: int, _frame: Any) -> None:
        proc.stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        proc.open_zenoh()
    except ProtocolError as exc:
        print(f"swarm agent: {exc}", file=sys.stderr)
        proc.close()
        return 2
    gc_policy.hand_over()  # the collector runs in the loop's idle slot from now on
    print(json.dumps({"ready": True, "uav": proc.uav, "mavlink": proc.opts.mavlink_url,
                      "start": [proc.core.target.ix, proc.core.target.iy]}), flush=True)
    rc = 0
    try:
        proc.loop()
        if proc.preflight_error:
            print(f"swarm agent: preflight failed: {proc.preflight_error}", file=sys.stderr)
            rc = 2
    except Exception:
        log.exception("agent %d failed", proc.uav)
        rc = 1
    finally:
        proc.close_zenoh()
        try:
            proc.write_outputs()
        except OSError as exc:
            print(f"swarm agent: cannot write results: {exc}", file=sys.stderr)
            rc = rc or 1
        proc.close()
    print(json.dumps({"stopped": True, "decisions": proc.counts.loop.decisions,
                      "setpoints": proc.counts.action.setpoints,
                      "decision_to_setpoint_ms":
                          percentiles(proc.latencies.decision_to_setpoint_ms)}), flush=True)
    return rc
