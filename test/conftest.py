"""Session-wide test environment.

Every ROS process a test starts (in process or as a child) inherits these:
discovery stays on localhost, and this test run has a ROS domain of its own,
claimed with a lock so that parallel runs on one machine never share one.
"""

from __future__ import annotations

import os

from delay_control.ros_env import apply_to_this_process, claim_domain

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
DOMAIN_ID = claim_domain()
apply_to_this_process(DOMAIN_ID)
os.environ.setdefault('MPLBACKEND', 'Agg')
# No real-time scheduling unless a test asks for it: a SCHED_FIFO loop competes with the rest of
# the suite for 2 cores (the realtime tests pass --realtime on).
os.environ['DELAY_CONTROL_REALTIME'] = 'off'
