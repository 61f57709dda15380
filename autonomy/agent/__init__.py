"""One UAV agent (the companion computer of one vehicle): its pure core and its process."""
