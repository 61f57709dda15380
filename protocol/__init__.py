"""What every process of the swarm shares: wire formats, keys, geodesy, config loading,
clocks and the mission definition. It imports no other project package."""
