"""The ROS 2 nodes: thin adapters over :mod:`delay_control.core`.

``plant_sim`` (the arm), ``delay_relay`` (the injected input delay),
``predictor_controller`` (PID, PD, PID+CTR, PD+CTR) and ``trajectory_generator``; each
module has a ``main()``.  ``compose`` runs several in one process on one executor.
Parameters are exactly :data:`delay_control.params.NODE_PARAMS`.
"""
