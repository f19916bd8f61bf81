"""The loop started by hand (``ros2 run`` x 4, default parameters), its rates seen from outside.

    .venv/bin/python bench/bench_by_hand.py [--duration 10] [--realtime] [--logs DIR]

Prints, per 1 s window, the commands per joint state (the controller's ``/effort_command``
against the plant's ``/joint_states``) and the relay's outputs per joint state, then the
minimum and median ratio of the windows after the first, the VM steal over the span and the
controller's last status.  ``--realtime``: the nodes keep their real-time defaults (SCHED_FIFO by
role, memory locked); without it they run with ``DELAY_CONTROL_REALTIME=off``.  A private ROS
domain (``ROS_DOMAIN_ID`` if set) and localhost discovery (delay_control.ros_env).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from delay_control.ros_env import apply_to_this_process, claim_domain
from delay_control.testing.probe import COUNTED, by_hand


def main() -> int:
    """Run the probe once and print its figures."""
    p = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    p.add_argument('--duration', type=float, default=10.0, help='seconds observed (1 s windows)')
    p.add_argument('--realtime', action='store_true', help="the nodes' real-time defaults (else real time off)")
    p.add_argument('--logs', type=Path, help='where the nodes log (default: a temporary directory)')
    args = p.parse_args()
    given = os.environ.get('ROS_DOMAIN_ID', '').strip()
    apply_to_this_process(int(given) if given else claim_domain())
    logs = args.logs or Path(tempfile.mkdtemp(prefix='bench_by_hand_'))
    r = by_hand(args.duration, realtime=args.realtime, logs=logs)
    print(f'by hand, real time {"defaults (on)" if r.realtime else "off"}, {args.duration:g} s from {r.started}; '
          f'logs in {logs}')
    print(f'  the loop closed (every counted topic seen) {r.closed_s:.2f} s after the start')
    print('  window  ' + '  '.join(f'{t:>28}' for t in COUNTED) + '  cmd/state  relayed/state')
    for w in r.windows:
        print(f'  {w["t"]:5.0f} s ' + '  '.join(f'{w["counts"][t]:>28}' for t in COUNTED)
              + f'  {w["ratio"]:9.3f}  {w["relayed_ratio"]:13.3f}')
    print(f'  commands per joint state (windows after the first): min {r.ratio_min:.3f}, median {r.ratio_median:.3f}, '
          f'over the span {r.ratio_total:.4f}')
    print(f'  VM steal over the windows: {r.steal_ms:.0f} ms')
    c = r.controller
    print(f'  controller: level {c.get("level", "?")} {c.get("message", "no diagnostics")!r}, '
          f'loop {c.get("loop_rate_hz", "?")} Hz, missed {c.get("missed_deadlines", "?")}, '
          f'sched {c.get("sched_policy", "?")} {c.get("sched_priority", "")}; exit codes {r.exit_codes}')
    return 1 if r.aborted else 0


if __name__ == '__main__':
    raise SystemExit(main())
