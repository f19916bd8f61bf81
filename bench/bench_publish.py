"""What one publication costs the publishing thread, by who reads it and by Fast DDS's publication mode.

The loop's executor thread publishes three messages a tick (joint states, command, reference), each
read in the same process (the composed loop) and by the recorder in another.  This times a
JointState-sized serialized message on the wall-clock publishers' QoS (``topics.PUBLISH``), 5000
publications 0.8 ms apart, in the publishing thread's own CPU time (``time.thread_time_ns``): with no
reader, a reader in the process, one in another process, and both; each with rmw_fastrtps's default
publication mode and with ``RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS`` (Fast DDS's own thread sends).
Each case runs in a process of its own (the mode is read when the participant is made), interleaved.

    .venv/bin/python bench/bench_publish.py [--repeats 2] [--count 5000]

Every process gets a private ROS domain and localhost discovery (delay_control.ros_env).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from delay_control.ros_env import claim_domain, ros_environ  # noqa: E402 -- after sys.path is set
from delay_control.run import procs  # noqa: E402 -- after sys.path is set

READERS = ('none', 'intra', 'ext', 'both')
MODES = ('default', 'ASYNCHRONOUS')

# A reader in another process: takes what comes until told to stop.
_READER = r'''
import sys
sys.path.insert(0, sys.argv[1])
import rclpy
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import JointState
from delay_control.nodes.process import shutdown_executor
from delay_control.nodes.qos import QOS_SUB
rclpy.init()
node = rclpy.create_node('bench_publish_reader')
node.create_subscription(JointState, '/bench_publish', lambda m: None, QOS_SUB, raw=True)
ex = EventsExecutor()
ex.add_node(node)
print('up', flush=True)
try:
    while rclpy.ok():
        ex.spin_once(timeout_sec=0.1)
except KeyboardInterrupt:
    pass
finally:
    shutdown_executor(ex, [node])
'''

# The publisher: argv readers, count; prints the p50 and p90 of the thread's CPU per publication, us.
_PUBLISHER = r'''
import sys, time
sys.path.insert(0, sys.argv[1])
import rclpy
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import JointState
from delay_control.nodes.process import shutdown_executor
from delay_control.nodes.qos import QOS_PUB, QOS_SUB
from delay_control.wire import JointStateEncoder
readers, count = sys.argv[2], int(sys.argv[3])
rclpy.init()
node = rclpy.create_node('bench_publish')
pub = node.create_publisher(JointState, '/bench_publish', QOS_PUB)
taken = [0]
if readers in ('intra', 'both'):
    node.create_subscription(JointState, '/bench_publish', lambda m: taken.__setitem__(0, taken[0] + 1), QOS_SUB,
                             raw=True)
ex = EventsExecutor()
ex.add_node(node)
want = {'none': 0, 'intra': 1, 'ext': 1, 'both': 2}[readers]
end = time.monotonic() + 20.0
while pub.get_subscription_count() < want and time.monotonic() < end:
    ex.spin_once(timeout_sec=0.05)
time.sleep(1.0)
enc = JointStateEncoder(['joint1', 'joint2'])
costs = []
for k in range(count):
    data = enc.encode(k, (0.1, 0.2), (0.3, 0.4), (0.5, 0.6))
    c0 = time.thread_time_ns()
    pub.publish(data)
    costs.append(time.thread_time_ns() - c0)
    ex.spin_once(timeout_sec=0)
    time.sleep(0.0008)
costs.sort()
print(f'{costs[len(costs) // 2] / 1e3:.1f} {costs[len(costs) * 9 // 10] / 1e3:.1f} {pub.get_subscription_count()}')
shutdown_executor(ex, [node])
'''


def one(readers: str, mode: str, count: int, logs: Path) -> tuple[float, float]:
    """p50 and p90 of the publishing thread's CPU per publication, us."""
    env = ros_environ(claim_domain())
    if mode != 'default':
        env['RMW_FASTRTPS_PUBLICATION_MODE'] = mode
    reader = None
    if readers in ('ext', 'both'):
        reader = procs.start('reader', [sys.executable, '-c', _READER, str(ROOT)], env, logs / 'reader.log')
        end = time.monotonic() + 30.0
        while 'up' not in (logs / 'reader.log').read_text() and time.monotonic() < end and reader.alive():
            time.sleep(0.05)
    try:
        out = subprocess.run([sys.executable, '-c', _PUBLISHER, str(ROOT), readers, str(count)], env=env,
                             capture_output=True, text=True, timeout=120, check=True).stdout.split()
    finally:
        if reader is not None:
            procs.stop([reader], (5.0, 2.0))
    want = {'none': 0, 'intra': 1, 'ext': 1, 'both': 2}[readers]
    if int(out[2]) != want:
        raise RuntimeError(f'{readers}: {out[2]} readers matched, expected {want}')
    return float(out[0]), float(out[1])


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--count', type=int, default=5000)
    a = ap.parse_args()
    logs = Path(tempfile.mkdtemp(prefix='bench_publish_'))
    got: dict[tuple[str, str], list[tuple[float, float]]] = {(r, m): [] for r in READERS for m in MODES}
    for _ in range(a.repeats):
        for r in READERS:
            for m in MODES:
                got[r, m].append(one(r, m, a.count, logs))
    print(f'publish CPU of the publishing thread, us (p50 / p90, median of {a.repeats}), {a.count} JointStates '
          f'on topics.PUBLISH, {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, load {os.getloadavg()[0]:.1f}')
    print('| readers | ' + ' | '.join(MODES) + ' |')
    print('|---|' + '---|' * len(MODES))
    for r in READERS:
        cells = [f'{statistics.median(v[0] for v in got[r, m]):.1f} / {statistics.median(v[1] for v in got[r, m]):.1f}'
                 for m in MODES]
        print(f'| {r} | ' + ' | '.join(cells) + ' |')


if __name__ == '__main__':
    main()
