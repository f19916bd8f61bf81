"""What the loop's own Python in the executor thread costs rclpy's floor, at the default scheduler.

The floor (``bench/floor_nodes.py``, the main job's shape ``one``: the four roles on one executor, the
recorder alone; serialized messages) runs with real time off, as a normal user's loop runs, in
interleaved pairs: as it is, and with ``--work`` busy Python in each role's callback (the real nodes'
share measured by profiling the composed loop: plant 60, controller 80, generator 20 and relay 20 us a
tick) and/or ``--relay-delay`` (its relay holds each message and releases it from ``delay_relay``'s C
thread, as the real relay does).  It prints each role's missed deadlines (a tick more than a period late; the
controller by the real one's rule, a state stepped more than a period after its stamp) and the
floor process's CPU per tick.

    .venv/bin/python bench/bench_floor_work.py [--pairs 2] [--duration 20] [--work plant=60,controller=80,...]

Every process gets a private ROS domain and localhost discovery (delay_control.ros_env).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from bench_loop import floor  # noqa: E402 -- after sys.path is set

from delay_control.realtime import steal_ms  # noqa: E402 -- after sys.path is set

ROLES = ('plant_sim', 'predictor_controller', 'trajectory_generator')


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--pairs', type=int, default=2)
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--work', default='', help='e.g. plant=60,controller=80,generator=20,relay=20')
    ap.add_argument('--relay-delay', type=float, default=0.0, metavar='S', help='e.g. 0.05')
    a = ap.parse_args()
    variant = {'work': a.work, 'relay_delay': a.relay_delay}
    when = time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())
    print(f'rclpy floor, shape one, real time off, {a.duration:g} s a run, {when}; the variant: '
          f'work {a.work or "none"}, relay delay {a.relay_delay:g} s')
    print('| pair | variant | ' + ' | '.join(f'{r} missed' for r in ROLES) + ' | loop us per tick | steal ms |')
    print('|---|---|' + '---|' * (len(ROLES) + 2))
    for i in range(a.pairs):
        for on in ((False, True) if i % 2 == 0 else (True, False)):
            timing: dict[str, dict[str, float]] = {}
            s0 = steal_ms()
            cpu = floor('raw', a.duration, rt=False, timing=timing, shape='one', **(variant if on else {}))
            steal = steal_ms() - s0
            missed = ' | '.join(f'{int(timing[r]["missed"])} of {int(timing[r]["samples"])}' if r in timing else '-'
                                for r in ROLES)
            print(f'| {i} | {"yes" if on else "no"} | {missed} | {cpu.get("plant_sim", float("nan")):.0f} | '
                  f'{steal:.0f} |', flush=True)


if __name__ == '__main__':
    main()
