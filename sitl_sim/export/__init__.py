"""``swarm export``: a run's search area, UAV tracks and confirmed targets as KML and GeoJSON."""
