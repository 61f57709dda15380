"""Ground-station tools for a running swarm: ``swarm status``, ``swarm ctl``, ``swarm view``.

They work on a real swarm as on a simulated one: the picture comes from Zenoh (every
agent's state, plan, map digest, area and confirmed targets) and the commands go to the
vehicles over MAVLink, as a ground station sends them.
"""
