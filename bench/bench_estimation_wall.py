"""The delay estimated online on the wall clock, through ROS: a step of the relay's delay, and the estimator's cost.

In one run of this script, on this machine:

1. ``--runs`` wall-clock runs (``delay-control run --clock wall``, default config, PD+CTR) whose relay
   delay steps from ``--before`` to ``--after`` ms at ``--at`` s, with ``delay_estimation: auto``,
   interleaved with as many at a fixed ``tau_hat`` (``--before`` + loop_delay): completed or
   aborted, RMS error per link; for auto, the estimate (the controller's estimator run again over the
   bag by ``report``, from the step records: the same pairing the node used) and ``tau_hat`` (the step
   records) against the delay the arm got (command -> applied effort, from stamps, ``report``'s
   per_command p50 in each 1 s window): when the estimate is within 2 ms of the new delay after the step,
   and the median |estimate - measured| over the run;
2. ``--cost-runs`` wall-clock runs at the default settings (config/default.yaml, constant 50 ms), a process
   per node, with ``--assumed-delay auto`` interleaved with as many without: the controller's CPU
   microseconds per tick (the run summary's ``cpu_us_per_tick``) and its timer callback's execution time
   per tick (the diagnostics' ``execution_time`` average, median over the windows) with and without the
   estimator, and the median |estimate - measured command -> applied effort| of the auto runs.

    .venv/bin/python bench/bench_estimation_wall.py [--runs 2] [--duration 12] [--at 6] [--config FILE] [--out DIR]

The machine may be shared: the figures are those of one run of this script.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402 -- after sys.path is set

from delay_control import configs, params  # noqa: E402 -- after sys.path is set
from delay_control.analysis import report  # noqa: E402 -- after sys.path is set
from delay_control.analysis.recording import load_recording  # noqa: E402 -- after sys.path is set
from delay_control.analysis.replay_plan import step_records  # noqa: E402 -- after sys.path is set
from delay_control.run.plan import GAP_MARGIN  # noqa: E402 -- after sys.path is set
from delay_control import step_log  # noqa: E402 -- after sys.path is set


def _run(out: Path, cfg_path: Path | None, duration: float, auto: bool, *extra: str) -> dict[str, Any]:
    cmd = [sys.executable, '-m', 'delay_control.cli', 'run', '--clock', 'wall', '--duration', str(duration),
           '--out', str(out), '--quiet', '--no-figures', *extra]
    if cfg_path is not None:
        cmd += ['--config', str(cfg_path)]
    if auto:
        cmd += ['--assumed-delay', 'auto']
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=duration + 180)
    summary = json.loads((out / 'summary.json').read_text()) if (out / 'summary.json').is_file() else {}
    return {'code': proc.returncode, 'summary': summary, 'tail': proc.stdout[-800:] + proc.stderr[-800:]}


def _analyse(out: Path, at: float, after_ms: float) -> dict[str, Any]:
    rec = load_recording(out / 'bag')
    data = report.analyse(rec).data
    delay = data['measured_delay']
    online = delay.get('online_estimate') or {}
    per = delay.get('per_command') or {}
    t0 = float(rec.states.stamp.min()) * 1e-9
    res: dict[str, Any] = {'rms_deg': data['error']['rms_deg']}
    measured = {w['t_s']: w['p50_ms'] for w in per.get('windows', [])}
    res['measured_p50_ms_by_s'] = measured
    series = online.get('series')
    if series:
        t, d = np.array(series['t_s']), np.array(series['delay_ms'])
        conf = np.array(series['confidence'])
        ok = conf >= 0.5
        res['estimate_p50_ms_by_s'] = {w['t_s']: w['delay_ms'] for w in online['windows']}
        # the measured figure's windows count from the first applied command; ours from the first state:
        # compare each estimate with the measured p50 of the window it falls in (1 s windows of stamps)
        first_applied = (per.get('windows') or [{'t_s': 0.0}])[0]['t_s']
        diffs = []
        for ti, di in zip(t[ok], d[ok]):
            m = measured.get(float(np.floor(ti - first_applied)))
            if m is not None:
                diffs.append(abs(di - m))
        res['median_abs_estimate_minus_measured_ms'] = float(np.median(diffs)) if diffs else None
        after = measured.get(float(np.floor(at + 2.0 - first_applied)))
        res['measured_after_ms'] = after
        target = after if after is not None else after_ms
        late = (t >= at) & ok & (np.abs(d - target) <= 2.0)
        # within 2 ms from then on
        within = None
        for i in np.flatnonzero((t >= at) & ok):
            if np.all(np.abs(d[(t >= t[i]) & ok] - target) <= 2.0):
                within = float(t[i] - at)
                break
        res['first_within_2ms_s_after_step'] = float(t[late][0] - at) if late.any() else None
        res['stays_within_2ms_s_after_step'] = within
    records = step_records(rec)
    if records is not None and (records[:, step_log.TAU_HAT] >= 0).any():
        tau = records[:, step_log.TAU_HAT] * 1e-6
        stamps = records[:, step_log.STATE_STAMP] * 1e-9 - t0
        good = records[:, step_log.STATE_STAMP] >= 0
        res['tau_hat_ms'] = {'before_step': float(tau[good & (stamps < at)][-1]),
                             'end': float(tau[-1])}
    del series
    return res


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--runs', type=int, default=2)
    ap.add_argument('--duration', type=float, default=12.0)
    ap.add_argument('--at', type=float, default=6.0, help='time of the step, s since the relay\'s first input')
    ap.add_argument('--before', type=float, default=50.0)
    ap.add_argument('--after', type=float, default=100.0)
    ap.add_argument('--out', type=Path)
    ap.add_argument('--cost-runs', type=int, default=2)
    ap.add_argument('--cost-duration', type=float, default=20.0)
    ap.add_argument('--config', type=Path, help='gains and the rest (default: config/default.yaml); the relay and '
                    'the assumed delay are set here')
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix='bench_estimation_'))
    out.mkdir(parents=True, exist_ok=True)
    cfg = configs.override(configs.load(a.config or configs.default_config()), 'delay_relay', delay_model='steps',
                           delay=a.before * 1e-3, delay_schedule=[a.at, a.after * 1e-3])
    cfg = configs.override(cfg, 'predictor_controller', assumed_delay=a.before * 1e-3)
    # the step leaves the relay silent for (after - before) ms: the plant must hold its command through it
    rise = max(0.0, a.after - a.before) * 1e-3
    timeout = max(params.merged('plant_sim', cfg.get('plant_sim', {}))['command_timeout'], rise + GAP_MARGIN + 0.01)
    cfg = configs.override(cfg, 'plant_sim', command_timeout=round(timeout, 6))
    cfg_path = out / 'step.yaml'
    configs.write(cfg_path, cfg, f'relay {a.before:g} -> {a.after:g} ms at {a.at:g} s')
    rows = []
    for i in range(a.runs):
        for auto in (True, False):
            name = f'{"auto" if auto else "fixed"}_{i}'
            got = _run(out / name, cfg_path, a.duration, auto)
            row: dict[str, Any] = {'run': name, 'code': got['code'],
                                   'completed': got['code'] == 0}
            if (out / name / 'bag').exists():
                row.update(_analyse(out / name, a.at, a.after))
            row['aborted'] = got['summary'].get('aborted', None)
            rows.append(row)
            print(json.dumps(row, default=str), flush=True)
    for i in range(a.cost_runs):
        for auto in (True, False):
            name = f'cost_{"auto" if auto else "off"}_{i}'
            got = _run(out / name, None, a.cost_duration, auto, '--processes', 'node')
            timing = got['summary'].get('timing', {}).get('predictor_controller', {})
            row = {'run': name, 'code': got['code'],
                   'controller_cpu_us_per_tick': got['summary'].get('cpu_us_per_tick', {}).get('predictor_controller'),
                   'controller_execution_us_per_tick': timing.get('execution_time_us')}
            if auto and (out / name / 'bag').exists():
                got_a = _analyse(out / name, a.cost_duration + 1.0, a.before)
                row['median_abs_estimate_minus_measured_ms'] = got_a.get('median_abs_estimate_minus_measured_ms')
                row['estimate_p50_ms_by_s'] = got_a.get('estimate_p50_ms_by_s')
                row['measured_p50_ms_by_s'] = got_a.get('measured_p50_ms_by_s')
            rows.append(row)
            print(json.dumps(row, default=str), flush=True)
    (out / 'bench_estimation_wall.json').write_text(json.dumps(rows, indent=1, default=str))
    print(f'wrote {out / "bench_estimation_wall.json"}')


if __name__ == '__main__':
    main()
