"""A foreign publisher on a loop topic, as issue 21 measured one: for the tests, the benchmark and by hand.

``python -m delay_control.testing.rogue --topic /effort_controller/commands [--rate 1000] [--duration 3]
[--name rogue] [--reliable] [--report FILE]`` publishes, on the environment's ROS domain, what would
move the arm: ``[30.0, 5.0]`` on a ``Float64MultiArray`` topic, or a ``JointState`` of both joints at
0.5 rad on ``/joint_states``.  It prints ``rogue up`` once its publisher exists, ``rogue publishing``
when it starts, and writes ``{"sent": N}`` to ``--report`` at the end (SIGINT ends it early).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

COMMAND = [30.0, 5.0]


def main(argv: Sequence[str] | None = None) -> int:
    """Publish until ``--duration`` is over or SIGINT."""
    p = argparse.ArgumentParser(prog='python -m delay_control.testing.rogue')
    p.add_argument('--topic', required=True)
    p.add_argument('--rate', type=float, default=1000.0, help='messages per second')
    p.add_argument('--duration', type=float, default=3.0, help='s of publishing')
    p.add_argument('--delay', type=float, default=0.0, help='s to wait after its publisher exists')
    p.add_argument('--name', default='rogue', help='its node name')
    p.add_argument('--reliable', action='store_true', help='reliable (default best effort, as the issue measured)')
    p.add_argument('--report', type=Path)
    args = p.parse_args(argv)

    import rclpy  # noqa: PLC0415 -- only when it runs
    from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: PLC0415 -- only when it runs
    from sensor_msgs.msg import JointState  # noqa: PLC0415 -- only when it runs
    from std_msgs.msg import Float64MultiArray  # noqa: PLC0415 -- only when it runs

    rclpy.init()
    node = rclpy.create_node(args.name)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE if args.reliable
                     else ReliabilityPolicy.BEST_EFFORT)
    states = args.topic.rstrip('/').endswith('joint_states')
    pub = node.create_publisher(JointState if states else Float64MultiArray, args.topic, qos)
    print('rogue up', flush=True)
    sent = 0
    try:
        time.sleep(args.delay)
        print('rogue publishing', flush=True)
        period = 1.0 / args.rate
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.duration:
            if states:
                msg = JointState(name=['joint1', 'joint2'], position=[0.5, 0.5], velocity=[0.0, 0.0],
                                 effort=[0.0, 0.0])
                msg.header.stamp = node.get_clock().now().to_msg()
            else:
                msg = Float64MultiArray(data=COMMAND)
            pub.publish(msg)
            sent += 1
            wait = t0 + sent * period - time.monotonic()
            if wait > 0:
                time.sleep(wait)
    except KeyboardInterrupt:
        pass
    finally:
        if args.report is not None:
            args.report.write_text(json.dumps({'sent': sent}), encoding='utf-8')
        print(f'rogue sent {sent}', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
