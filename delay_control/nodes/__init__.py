"""The ROS 2 nodes: thin adapters over :mod:`delay_control.core` (one doc/<node>.md each).

The nodes: ``plant_sim``, ``delay_relay``, ``predictor_controller``, ``trajectory_generator``
(:class:`~delay_control.nodes.base.LoopNode` each); ``compose`` runs them in one process.
What they share, public for ``run``, ``analysis.play``, tests and benchmarks: ``stamps``,
``messages``, ``qos``, ``parameters``, ``pacing``, ``diagnostics``, ``gate``, ``scheduling``,
``process`` (the one ``main()`` path).
"""
