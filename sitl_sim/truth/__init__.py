"""Ground truth of a simulated run: moving targets, the prior report, the sensor model, and
the scores measured against it (targets found and coverage; the swarm's claims)."""
