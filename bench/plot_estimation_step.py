"""Draw a run's delay estimate against the delay the arm got: the README's figure of a step of the relay's delay.

    .venv/bin/python bench/plot_estimation_step.py BAG OUT.png [--title TEXT]

From the bag alone: the estimate (the controller's estimator run again by ``report`` over the commands
and efforts, the pairing of the step records), ``tau_hat`` (the step records) and the age of the command
in effect at each state (command -> applied effort, from stamps: ``report``'s per_command).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402 -- after sys.path is set

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402 -- after the backend is chosen
import numpy as np  # noqa: E402 -- after sys.path is set

from delay_control import step_log  # noqa: E402 -- after sys.path is set
from delay_control.analysis import metrics, report  # noqa: E402 -- after sys.path is set
from delay_control.analysis.recording import load_recording  # noqa: E402 -- after sys.path is set
from delay_control.analysis.replay_plan import step_records  # noqa: E402 -- after sys.path is set


def main() -> None:
    """Draw the figure."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bag', type=Path)
    ap.add_argument('out', type=Path)
    ap.add_argument('--title', default='')
    a = ap.parse_args()
    rec = load_recording(a.bag)
    data = report.analyse(rec).data['measured_delay']
    online = data['online_estimate']['series']
    st = rec.states
    t0 = int(st.stamp.min())
    records = step_records(rec)
    order = np.argsort(st.stamp, kind='stable')
    period = float(np.median(np.diff(st.stamp[order])))
    u = rec.command_columns(rec.command)
    n = min(len(u), len(records))
    t_age, age_ms, _ = metrics.command_age(st.stamp[order] - int(round(period)), st.extra[order], u[:n],
                                          records[:n, step_log.STATE_STAMP])
    good = records[:, step_log.STATE_STAMP] >= 0
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot((t_age - t0) * 1e-9, age_ms, color='0.7', lw=0.8, label='command -> applied effort (stamps), per state')
    conf = np.array(online['confidence'])
    t_est, d_est = np.array(online['t_s']), np.array(online['delay_ms'])
    ax.plot(t_est[conf >= 0.5], d_est[conf >= 0.5], '.', ms=3, color='tab:blue', label='estimate (confidence >= 0.5)')
    ax.plot(t_est[conf < 0.5], d_est[conf < 0.5], 'x', ms=3, color='tab:orange', label='estimate (not followed)')
    if (records[:, step_log.TAU_HAT] >= 0).any():
        ax.plot((records[good, step_log.STATE_STAMP] - t0) * 1e-9, records[good, step_log.TAU_HAT] * 1e-6,
                color='tab:green', lw=1.2, label='tau_hat (step records)')
    ax.set_xlabel('t, s (state stamps)')
    ax.set_ylabel('delay, ms')
    ax.set_title(a.title or f'{rec.name}: the delay estimated online')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f'wrote {a.out}')


if __name__ == '__main__':
    main()
