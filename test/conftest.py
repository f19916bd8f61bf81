"""Session-wide test environment.

Every ROS process a test starts (in process or as a child) inherits these:
discovery stays on localhost, and this test run has a ROS domain of its own,
claimed with a lock so that parallel runs on one machine never share one.
"""

from __future__ import annotations

import os
import sys

# No real-time scheduling unless a test asks for it: a SCHED_FIFO loop competes with the rest of
# the suite for 2 cores (the realtime tests pass --realtime on).  Set before delay_control is
# imported: the nodes' realtime.* defaults are read from it then (delay_control.params.REALTIME_ENV),
# for the nodes a test makes in this process and those it starts by hand as children.
os.environ['DELAY_CONTROL_REALTIME'] = 'off'
assert 'delay_control.params' not in sys.modules, 'delay_control.params was imported before the suite set its env'

from delay_control.ros_env import apply_to_this_process, claim_domain  # noqa: E402 -- after the env above

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
DOMAIN_ID = claim_domain()
apply_to_this_process(DOMAIN_ID)
os.environ.setdefault('MPLBACKEND', 'Agg')
