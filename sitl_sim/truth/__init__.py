"""Ground truth of a simulated run: moving targets, the prior report, the sensor model."""
