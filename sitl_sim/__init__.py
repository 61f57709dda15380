"""Simulation around the search: ground truth, vehicles (the bundled one, and real ArduPilot
SITL instances: :mod:`sitl_sim.ardupilot`), the world, the fast simulation, and the
compositions over them (the bench and the SITL launcher)."""
