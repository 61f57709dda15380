"""``swarm sitl``: the launcher of a multi-process SITL swarm, its supervision and report."""
