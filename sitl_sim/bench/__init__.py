"""``swarm bench``: the paper's comparison of the search methods in the fast simulation."""
