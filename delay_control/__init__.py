"""delay_control: predictor-based input-delay compensation for robot arms.

The maths lives in :mod:`delay_control.core` (numpy, no ROS); the ROS 2 nodes in
:mod:`delay_control.nodes` adapt it to topics and parameters.
"""

__version__ = '0.1.0'
