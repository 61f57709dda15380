"""One UAV agent (the companion computer of one vehicle): its pure core and its process.

* :mod:`~autonomy.agent.core` -- the pure core (merge, peers, DMPC decisions);
  :mod:`~autonomy.agent.config` -- its one config, :class:`AgentConfig`;
* :mod:`~autonomy.agent.cli` -- ``swarm agent``: flags -> :mod:`~autonomy.agent.options`,
  configs, signals, run;
* :mod:`~autonomy.agent.process` -- the loop that wires the parts below;
* :mod:`~autonomy.agent.link` -- the vehicle link (telemetry, action, companion convention);
* :mod:`~autonomy.agent.bus` -- the Zenoh side (publishers, subscribers, intake);
* :mod:`~autonomy.agent.trigger` -- when a decision is ready (radius, pass, bounded wait);
* :mod:`~autonomy.agent.clock`, :mod:`~autonomy.agent.intel`,
  :mod:`~autonomy.agent.gc_policy`, :mod:`~autonomy.agent.report` -- sim time, the
  intelligence prior, the collector policy, the result files.
"""
