"""The bundled MAVLink vehicle simulator (an ArduPilot stand-in): physics, services, server.

``swarm vehicle`` (:mod:`sitl_sim.vehicle.cli`) runs one; the modules, lowest first:
:mod:`~sitl_sim.vehicle.config` (VehicleConfig), :mod:`~sitl_sim.vehicle.frame`
(LocalFrame), :mod:`~sitl_sim.vehicle.streams` (ArduPilot's stream groups and the rates a
link starts with), :mod:`~sitl_sim.vehicle.params`, :mod:`~sitl_sim.vehicle.physics`,
:mod:`~sitl_sim.vehicle.speed`, :mod:`~sitl_sim.vehicle.battery`,
:mod:`~sitl_sim.vehicle.fence`, :mod:`~sitl_sim.vehicle.events`,
:mod:`~sitl_sim.vehicle.plans`, :mod:`~sitl_sim.vehicle.auto` (AUTO),
:mod:`~sitl_sim.vehicle.guided` (guided points from peers),
:mod:`~sitl_sim.vehicle.autopilot` (the stepped flight core that holds those parts),
:mod:`~sitl_sim.vehicle.telemetry`, :mod:`~sitl_sim.vehicle.links`,
:mod:`~sitl_sim.vehicle.routing`, :mod:`~sitl_sim.vehicle.plan_transfer`,
:mod:`~sitl_sim.vehicle.handlers`, :mod:`~sitl_sim.vehicle.server` (Vehicle) and
:mod:`~sitl_sim.vehicle.truth` (VehicleTruth over Zenoh, for the CLI only).
"""

from sitl_sim.vehicle.config import VehicleConfig, VehicleError
from sitl_sim.vehicle.frame import LocalFrame
from sitl_sim.vehicle.physics import VehiclePose
from sitl_sim.vehicle.server import Vehicle

__all__ = ["LocalFrame", "Vehicle", "VehicleConfig", "VehicleError", "VehiclePose"]
