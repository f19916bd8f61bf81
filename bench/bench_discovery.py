"""How late a run's processes find a newcomer's publisher, with Fast DDS's defaults and with the run's profile.

    .venv/bin/python bench/bench_discovery.py [--watchers 4] [--trials 5]

What a foreign publisher meets (issue 21): the run's processes are up, each polling its graph;
then a process they do not know (default Fast DDS settings, like any other user's node) makes a
publisher.  ``--watchers`` watcher processes (one participant each, started one after another, as
a run starts its processes) poll ``get_publishers_info_by_topic`` every 5 ms and report when they
first see the newcomer's publisher; the newcomer reports when it made it.  Each trial runs twice,
interleaved: the watchers with Fast DDS's defaults, and with the profile ``run`` gives its processes
(``delay_control.ros_env.dds_profile``: announcements every ``ANNOUNCEMENT_PERIOD``).  Every
process is on a private ROS domain, localhost discovery, and is ended by its pid.  Prints, per
setting, how many sightings came within 20 ms and within 400 ms, and the median and worst lateness.

One run, 2026-12-20 ~20:45 UTC, this 2-core VM beside another engineer's wall-clock benches (load
average 2.8), ``--trials 4 --watchers 4``: Fast DDS defaults 10 of 16 within 400 ms, worst 2752 ms
(1996-2752 ms in 4 of 16); the run's profile 16 of 16 within 400 ms, worst 377 ms (one trial's four
sightings all at 371-377 ms: the newcomer itself late under the load).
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

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from delay_control.ros_env import ANNOUNCEMENT_PERIOD, claim_domain, dds_profile, ros_environ
from delay_control.run import procs

TOPIC = '/bench_discovery'
WATCHER = """
import sys, time, rclpy
rclpy.init()
node = rclpy.create_node('watcher')
print('up', flush=True)
end = time.time() + float(sys.argv[1])
while time.time() < end:
    if node.get_publishers_info_by_topic(sys.argv[2]):
        print(f'seen {time.time():.6f}', flush=True)
        break
    time.sleep(0.005)
"""
NEWCOMER = """
import sys, time, rclpy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node('newcomer')
node.create_publisher(Int32, sys.argv[1], 10)
print(f'made {time.time():.6f}', flush=True)
time.sleep(float(sys.argv[2]))
"""


def _line(proc: subprocess.Popen, word: str, timeout: float) -> str | None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            return None
        if line.startswith(word):
            return line.split()[1] if ' ' in line.strip() else line
    return None


def trial(env: dict[str, str], watcher_env: dict[str, str], watchers: int) -> list[float]:
    """Each watcher's lateness, s (``inf``: not seen within 6 s)."""
    children: list[procs.Child] = []
    try:
        for i in range(watchers):  # each prints to a pipe (procs.start without a log), read line by line
            children.append(procs.start(f'watcher{i}', [sys.executable, '-c', WATCHER, '20', TOPIC], watcher_env, None))
            _line(children[-1].proc, 'up', 30.0)
            time.sleep(0.5)
        time.sleep(1.0)
        children.append(procs.start('newcomer', [sys.executable, '-c', NEWCOMER, TOPIC, '7'], env, None))
        made = float(_line(children[-1].proc, 'made', 30.0) or 'nan')
        out = []
        for c in children[:-1]:
            seen = _line(c.proc, 'seen', 7.0)
            out.append(float(seen) - made if seen else float('inf'))
        return out
    finally:
        procs.stop(children, (5.0, 1.0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--watchers', type=int, default=4)
    ap.add_argument('--trials', type=int, default=5)
    args = ap.parse_args()
    env = ros_environ(claim_domain())
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    with tempfile.TemporaryDirectory() as tmp:
        profiled = {**env, **dds_profile(Path(tmp) / 'profile.xml', env)}
        results: dict[str, list[float]] = {'Fast DDS defaults': [], f'run profile ({ANNOUNCEMENT_PERIOD:g} s)': []}
        for i in range(args.trials):
            for name, watcher_env in zip(results, (env, profiled)):
                late = trial(env, watcher_env, args.watchers)
                results[name].extend(late)
                print(f'trial {i + 1} {name}: ' + ', '.join(f'{x * 1e3:.0f}' for x in late) + ' ms', flush=True)
    for name, late in results.items():
        quick, soon = sum(x <= 0.020 for x in late), sum(x <= 0.400 for x in late)
        print(f'{name}: {quick} of {len(late)} within 20 ms, {soon} within 400 ms; median '
              f'{statistics.median(late) * 1e3:.0f} ms, worst {max(late) * 1e3:.0f} ms')
    return 0


if __name__ == '__main__':
    os.environ.setdefault('PYTHONUNBUFFERED', '1')
    sys.exit(main())
