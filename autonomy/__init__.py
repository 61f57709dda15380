"""swarm-search's search: the pure core (``autonomy.core``), the agent (``autonomy.agent``)
and the ``swarm`` command (``autonomy.cli``)."""
