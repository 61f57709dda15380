"""Simulation around the search: ground truth, vehicles, the world, the fast simulation,
and the compositions over them (the bench and the SITL launcher)."""
