"""What a run shows: tracking error, torques, applied delay, loop timing, drops, message counts.

The numbers come from the bag.  Tracking error, peak torques, the measured delay and
the stamp timing come from :func:`delay_control.analysis.report.analyse` (reference at
each state's stamp minus the measured position; see :mod:`delay_control.analysis.metrics`).
Loop timing and drops also come from the
nodes' ``/diagnostics`` in the bag and their final counters; the message counts compare
what every node said it published (exact, from its stop reply) with what the bag holds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from delay_control import topics
from delay_control.analysis.metrics import longest_interval, reference_at
from delay_control.diagnostic_names import node_of
from delay_control.nodes.pacing import BEHIND_SHARE
from delay_control.run.outcome import Outcome
from delay_control.run.plan import RunPlan, realtime_refused, realtime_text

#: The recorded names of the topics the summary reads.
STATES, REFERENCE, COMMAND, APPLIED, DIAGNOSTICS = (t.resolved for t in (
    topics.JOINT_STATES, topics.REFERENCE, topics.COMMAND, topics.APPLIED, topics.DIAGNOSTICS))
#: Diagnostics keys reported per node (loop timing).
_TIMING = ('loop_rate_hz', 'period_p50_ms', 'period_p99_ms', 'period_max_ms')
#: Counters that mean a message was dropped, refused or replaced, per node.
_DROPS = {'delay_relay': ('dropped', 'overflow', 'superseded', 'failed'),
          'plant_sim': ('bad_commands', 'stale_steps', 'clamped_steps'),
          'predictor_controller': ('zero_commands', 'bad_states', 'bad_references', 'stale_states',
                                   'stale_references', 'missing_references')}
#: A run that ends within this long (s) after a stall of at least STALL_MS ms is said to have followed it.
STALL_BEFORE_S = 1.0
#: A stall this long is beyond the loop's own jitter (its period p99 is a few ms) and the delay it compensates.
STALL_MS = 50.0


def _num(text: Any) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _finite(values: list[float]) -> list[float]:
    return [v for v in values if math.isfinite(v)]


# --- arrays from the bag -------------------------------------------------------------------


def series(bag: Any, joints: list[str]) -> dict[str, np.ndarray]:
    """States, reference at their stamps, commands held at their stamps; ``t`` from the first reference."""
    states = bag.joint_states(STATES, joints)
    ref = bag.joint_trajectory(REFERENCE, joints)
    order = np.argsort(states.stamp, kind='stable')
    stamp = states.stamp[order]
    q = states.position[order]
    q_ref, _, inside = reference_at(ref.stamp, ref.positions, stamp)
    u = np.full_like(q, np.nan)
    if COMMAND in bag.topics and bag.topics[COMMAND].message_count:
        cmd = bag.multi_array(COMMAND)
        idx = np.searchsorted(cmd.log_time, stamp, side='right') - 1
        ok = idx >= 0
        k = min(cmd.data.shape[1], len(joints))
        u[ok, :k] = cmd.data[idx[ok], :k]
    t0 = ref.stamp.min() if ref.stamp.size else (stamp[0] if stamp.size else 0)
    keep = inside
    return {'t': (stamp[keep] - t0) * 1e-9, 'q': q[keep], 'q_ref': q_ref[keep], 'u': np.nan_to_num(u[keep]),
            'effort': states.effort[order][keep]}


def _analysis(bag_path: Path) -> tuple[dict[str, Any], str]:
    """The analysis package's report of the bag, and where it came from."""
    from delay_control.analysis.recording import load_recording  # noqa: PLC0415 -- the 'bag' extra
    from delay_control.analysis.report import analyse  # noqa: PLC0415 -- the 'bag' extra

    return analyse(load_recording(bag_path)).data, 'delay_control.analysis.report.analyse'


def lockstep_shift(bag: Any, rate_hz: float, max_samples: int = 10000) -> dict[str, Any] | None:
    """Lockstep: the applied delay as the sample shift between the commands and the relay's output.

    One message per step on both topics, in order, so the shift is exact: the smallest
    ``d`` with ``output[i + d] == command[i]`` for every ``i``.  (Log times are no help
    here: the recorder's sim clock lags its messages.)  ``effort_matches`` checks that
    the plant applied exactly that: the effort of state ``k + 1`` is output ``k``.
    """
    if not all(t in bag.topics and bag.topics[t].message_count for t in (COMMAND, APPLIED)):
        return None
    cmd = bag.multi_array(COMMAND).data
    out = bag.multi_array(APPLIED).data
    n = min(len(cmd), len(out))
    if n == 0 or cmd.shape[1] != out.shape[1]:
        return None
    for d in range(min(n, max_samples)):
        if np.array_equal(out[d:n], cmd[: n - d]):
            break
    else:
        return {'samples': None, 'ms': None, 'method': 'no exact shift found'}
    res: dict[str, Any] = {'samples': d, 'ms': d * 1e3 / rate_hz,
                           'method': 'exact sample shift from effort_command to the relay output'}
    if STATES in bag.topics:
        eff = bag.joint_states(STATES).effort
        m = min(len(eff) - 1, n)
        # the plant clamps at its torque limit; compare where the command was within it
        ok = np.isfinite(out[:m]).all(axis=1)
        res['effort_matches'] = bool(np.array_equal(eff[1:m + 1][ok], out[:m][ok])) if m > 0 else None
    return res


# --- diagnostics ---------------------------------------------------------------------------


def diagnostics_by_node(bag: Any) -> dict[str, list[dict[str, str]]]:
    """Every recorded diagnostics status, by node name (no leading /; old and new naming), in order."""
    out: dict[str, list[dict[str, str]]] = {}
    if DIAGNOSTICS not in bag.topics or not bag.topics[DIAGNOSTICS].message_count:
        return out
    for sample in bag.diagnostics(DIAGNOSTICS):
        for st in sample.status:
            out.setdefault(node_of(st.name), []).append({**st.values, 'level': str(st.level), 'message': st.message})
    return out


def timing(diag: dict[str, list[dict[str, str]]]) -> dict[str, dict[str, float]]:
    """Per node: median loop rate and period p50, worst p99 and max over the run; missed deadlines.

    ``period_p99_steady_ms``: the worst p99 of the windows between the first and the last.

    Also the execution time per tick (controller_manager's ``execution_time.*`` keys, us): the
    median of the windows' averages and the worst maximum (NaN in bags recorded before them).
    """
    out: dict[str, dict[str, float]] = {}
    for node, rows in diag.items():
        # the first window may include the wait before the start, the last one the stop
        core = rows[1:-1] if len(rows) > 2 else rows
        d: dict[str, float] = {}
        rates = _finite([_num(r.get('loop_rate_hz')) for r in core])
        d['loop_rate_hz'] = float(np.median(rates)) if rates else math.nan
        p50 = _finite([_num(r.get('period_p50_ms')) for r in core])
        d['period_p50_ms'] = float(np.median(p50)) if p50 else math.nan
        for key in ('period_p99_ms', 'period_max_ms'):
            vals = _finite([_num(r.get(key)) for r in rows])
            d[key] = max(vals) if vals else math.nan
        # the steady loop's worst: without the start's and the stop's windows (a bench's floor has neither)
        steady = _finite([_num(r.get('period_p99_ms')) for r in core])
        d['period_p99_steady_ms'] = max(steady) if steady else math.nan
        d['missed_deadlines'] = _num(rows[-1].get('missed_deadlines'))
        avg = _finite([_num(r.get('execution_time.average')) for r in core])
        d['execution_time_us'] = float(np.median(avg)) if avg else math.nan
        worst = _finite([_num(r.get('execution_time.max')) for r in rows])
        d['execution_time_max_us'] = max(worst) if worst else math.nan
        out[node] = d
    return out


def stalls(bag: Any, ended: bool) -> dict[str, Any]:
    """The longest the recorder went without a joint state (its log times: the loop's worst stall).

    For a run that ended early, also the longest such gap in its last :data:`STALL_BEFORE_S`
    (``stall_before_end``): what the end may have followed.  Times are from the first joint state.
    """
    if STATES not in bag.topics or not bag.topics[STATES].message_count:
        return {}  # e.g. a drive that never came
    t = np.sort(bag.raw(STATES).log_time)
    out: dict[str, Any] = {'stall': longest_interval(t)}
    if ended and t.size > 1:
        tail = t[t >= t[-1] - round(STALL_BEFORE_S * 1e9)]
        gap = longest_interval(tail)
        if gap is not None:
            shift = float((tail[0] - t[0]) * 1e-9)
            out['stall_before_end'] = {**gap, 'start_s': gap['start_s'] + shift, 'end_s': gap['end_s'] + shift}
    return out


def relay_delay(diag: dict[str, list[dict[str, str]]]) -> dict[str, float] | None:
    """The delay the relay applied, from its diagnostics: mean (weighted by relayed messages), p99, max, ms."""
    rows = diag.get('delay_relay')
    if not rows:
        return None
    means, weights, p99, mx = [], [], [], []
    last_relayed = 0.0
    for r in rows:
        relayed = _num(r.get('relayed'))
        n = relayed - last_relayed if math.isfinite(relayed) else math.nan
        last_relayed = relayed if math.isfinite(relayed) else last_relayed
        m = _num(r.get('applied_delay_mean_ms'))
        if math.isfinite(m) and n > 0:
            means.append(m)
            weights.append(n)
        p99 += _finite([_num(r.get('applied_delay_p99_ms'))])
        mx += _finite([_num(r.get('applied_delay_max_ms'))])
    if not means:
        return None
    return {'mean_ms': float(np.average(means, weights=weights)), 'p99_ms': max(p99) if p99 else math.nan,
            'max_ms': max(mx) if mx else math.nan}


#: Relay diagnostics and the arm's command age agree within this, ms (beyond the loop's steady latency).
AGREE_MS = 5.0


def delay_agreement(relay: dict[str, float] | None, arm: dict[str, Any] | None) -> dict[str, Any] | None:
    """Whether the relay's worst window and the age of the arm's commands in the bag tell the same, and if not why.

    The relay measures its own hold (arrival to publication); the bag shows how old the command in
    effect at each of the plant's states was (``report``'s ``per_command``), which adds the loop's
    steady latency (read, compute, transport, latch: the medians' difference) and whatever held
    the previous command longer (a late controller tick, a stalled plant).  Worst 1 s windows, the
    first and last left out (start and stop).
    """
    if not relay or not arm or not arm.get('windows'):
        return None
    windows = arm['windows'][1:-1] if len(arm['windows']) > 2 else arm['windows']
    worst = max(windows, key=lambda w: w['p99_ms'])
    steady = arm['p50_ms'] - relay['mean_ms']
    arm_p99, relay_p99 = worst['p99_ms'] - steady, relay['p99_ms']
    out = {'relay_p99_ms': relay_p99, 'arm_p99_ms': worst['p99_ms'], 'at_s': worst['t_s'], 'steady_ms': steady}
    if arm_p99 > relay_p99 + AGREE_MS:
        out['verdict'] = (f'the arm got older commands than the relay held: at t = {worst["t_s"]:g} s the command '
                          f'in effect was p99 {worst["p99_ms"]:.1f} ms old, the relay held none past p99 '
                          f'{relay_p99:.1f} ms in any window; the rest was added outside the relay (a late '
                          'controller tick holds the previous command; a stalled plant applies it late)')
    elif relay_p99 > arm_p99 + AGREE_MS:
        out['verdict'] = (f"the relay's worst window (p99 {relay_p99:.1f} ms) does not reach the arm (its worst: "
                          f'p99 {worst["p99_ms"]:.1f} ms at t = {worst["t_s"]:g} s, {steady:.1f} ms of it the '
                          "loop's steady latency): the commands it held long were superseded by newer ones "
                          'before the plant applied them, or the relay was stalled after it had sent them')
    else:
        out['verdict'] = (f'agree: relay p99 {relay_p99:.1f} ms, the arm p99 {worst["p99_ms"]:.1f} ms at worst '
                          f'(t = {worst["t_s"]:g} s) of which {steady:.1f} ms is the loop\'s steady latency')
    return out


# --- the summary ---------------------------------------------------------------------------


#: Steal above this share of the CPUs' time, or other processes above this many cores, is named as a cause.
STEAL_SHARE, OTHER_CORES = 0.02, 0.2


def machine(outcome: Outcome, diag: dict[str, list[dict[str, str]]]) -> dict[str, Any] | None:
    """The whole machine over the experiment: the run's cores, other processes' cores, the VM's steal.

    From ``/proc`` at the experiment's start and stop (:func:`~delay_control.run.outcome.machine_between`),
    the worst 1 s window of steal from the nodes' diagnostics.  The run's cores are unknown (``None``)
    where one of its processes had ended before the stop.
    """
    m = outcome.machine
    if not m or not m.get('span_s'):
        return None
    span, cpus, run = m['span_s'], m['cpus'], m['run_cpu_s']
    windows = _finite([_num(r.get('steal_ms')) for rows in diag.values() for r in rows])
    return {'span_s': span, 'cpus': int(cpus), 'run_cores': None if run is None else run / span,
            'other_cores': m['other_cpu_s'] / span, 'steal_s': m['steal_s'],
            'steal_share': m['steal_s'] / (span * cpus), 'steal_window_max_ms': max(windows) if windows else None}


def steal_text(mc: dict[str, Any]) -> str:
    """The VM's steal over the run, and its worst 1 s window, in words."""
    peak = mc['steal_window_max_ms']
    return (f'VM steal {mc["steal_s"]:.2f} s ({mc["steal_share"]:.0%} of the CPUs\' time'
            + (f', up to {peak:.0f} ms in a 1 s window)' if peak is not None else ')'))


def behind(s: dict[str, Any]) -> dict[str, Any] | None:
    """Whether the loop fell behind the wall clock, and what the run measured that says why.

    Behind: a node missed ``BEHIND_SHARE`` of its deadlines.  The causes named are the ones
    measured in the same run: the VM's steal, other processes' CPU, real time refused, the run's
    own demand against the CPUs.  A torque-limit abort that follows is the loop's lateness showing:
    the command at the arm was older than the delay the predictor assumes.
    """
    if s['clock'] == 'lockstep' or not s.get('run_s'):  # lockstep keeps no wall clock; a run that never started
        return None
    ticks = max(s['run_s'] * s['rate_hz'], 1.0)
    missed = {n: d['missed_deadlines'] for n, d in s.get('timing', {}).items()
              if n not in ('stamps_ms', 'delay_relay') and math.isfinite(d.get('missed_deadlines', math.nan))}
    if not missed:
        return None
    worst = max(missed, key=missed.get)
    share = missed[worst] / ticks
    if share < BEHIND_SHARE:
        return None
    causes = []
    mc = s.get('machine')
    if mc and mc['steal_share'] >= STEAL_SHARE:
        causes.append(f'the hypervisor held the VM\'s CPUs: {steal_text(mc)}')
    if mc and mc['other_cores'] >= OTHER_CORES:
        causes.append(f'other processes used {mc["other_cores"]:.2f} of the {mc["cpus"]} cores')
    refused = realtime_refused(s.get('realtime') or {})
    if refused:
        causes.append('real time was refused (the warning at the start says how to grant it), so every thread '
                      'of the machine shared the default scheduler with the loop')
    if mc and (mc['run_cores'] or 0.0) >= 0.75 * mc['cpus']:
        causes.append(f'the run itself needed {mc["run_cores"]:.2f} of the {mc["cpus"]} cores')
    arm = ((s.get('applied_delay') or {}).get('measured') or {}).get('per_command')
    age = (f'; the command in effect at the arm was p99 {arm["p99_ms"]:.0f} ms old (max {arm["max_ms"]:.0f}) '
           f'where the predictor assumes {s["tau_hat_ms"]:g} ms' if arm else '')
    aborted = s['status'] == 'failed' and 'torque limit' in (s.get('reason') or '')
    lead = ('the torque limit was reached while the loop was behind the wall clock' if aborted else
            'the loop fell behind the wall clock')
    why = ('; measured in this run: ' + '; '.join(causes)) if causes else (
        '; no steal, other load or refused real time was measured: the loop\'s own work did not fit its period')
    return {'node': worst, 'missed_share': share, 'causes': causes,
            'verdict': f'{lead}: {worst} missed {share:.0%} of its deadlines{age}{why}'}


def messages(outcome: Outcome, excluded: Sequence[str] = ()) -> dict[str, dict[str, Any]]:
    """Published (exact, from the nodes) against recorded, per topic (``excluded``: left out on purpose)."""
    out: dict[str, dict[str, Any]] = {}
    for topic in sorted(set(outcome.published) | set(outcome.recorded)):
        pub = outcome.published.get(topic)
        if topic in excluded:
            out[topic] = {'published': pub, 'recorded': None, 'lost': None, 'excluded': True}
            continue
        rec = outcome.recorded.get(topic, 0)
        out[topic] = {'published': pub, 'recorded': rec, 'lost': None if pub is None else max(pub - rec, 0)}
    return out


def foreign(outcome: Outcome) -> dict[str, Any]:
    """Who else published on the loop's topics: each foreign publisher, its messages, what the nodes refused.

    ``publishers``: as the orchestrator found them, each with the messages of foreign writers counted on
    its topic from the find on (several foreign publishers on one topic share that count);
    ``by_topic``: the count by writer (:meth:`delay_control.run.graph_watch.GraphWatch.counts`);
    ``refused``: per node and watched subscription, messages refused (nodes/sources.py): from the node's
    stop reply, else its newest diagnostics.
    """
    counts = outcome.foreign_counts
    pubs = [{**f, 'messages': (counts.get(f['topic']) or {}).get('foreign')} for f in outcome.foreign]
    # the stop replies' counts (exact), else the newest diagnostics' (a failed run's stop may go unanswered)
    sources_of = {n: (outcome.node_reports.get(n) or {}).get('counters') or outcome.diagnostics.get(n) or {}
                  for n in {*outcome.node_reports, *outcome.diagnostics}}
    refused = {n: {k.split('.')[0]: int(float(v)) for k, v in c.items() if k.endswith('.refused') and float(v)}
               for n, c in sources_of.items()}
    return {'publishers': pubs, 'by_topic': counts, 'refused': {n: v for n, v in refused.items() if v}}


def build(plan: RunPlan, outcome: Outcome) -> dict[str, Any]:
    """The summary of a run (``summary.json``), with its ``behind`` verdict where the loop fell behind."""
    summary = _measured(plan, outcome)
    if (late := behind(summary)) is not None:
        summary['behind'] = late
    return summary


def _measured(plan: RunPlan, outcome: Outcome) -> dict[str, Any]:
    """What the run and its bag measured (as far as the bag lets the analysis go)."""
    from delay_control.bag import bag_info, open_bag  # noqa: PLC0415 -- the 'bag' extra

    ctrl, relay = plan.config['predictor_controller'], plan.config['delay_relay']
    tau_hat = ctrl['assumed_delay'] + (0.0 if plan.lockstep else ctrl['loop_delay'])
    err = outcome.error
    summary: dict[str, Any] = {
        'status': outcome.status,
        'exit_code': outcome.exit_code,
        'failed_node': err.node if err is not None else None,
        'reason': err.reason if err is not None else None,
        'clock': plan.clock, 'plant': plan.plant, 'single_process': plan.single_process,
        'processes': plan.processes, 'process_groups': {name: list(g) for name, g in plan.groups},
        'ros_domain_id': outcome.domain_id,
        'controller': ctrl['controller'], 'delay_ms': relay['delay'] * 1e3,
        'assumed_delay_ms': ctrl['assumed_delay'] * 1e3, 'tau_hat_ms': tau_hat * 1e3,
        'delay_estimation': ctrl.get('delay_estimation', 'off'),
        'duration_s': plan.duration, 'rate_hz': plan.rate_hz, 'steps': plan.steps if plan.lockstep else None,
        'connect_s': outcome.connect_s, 'run_s': outcome.run_s,
        'cpu_s': outcome.cpu_s, 'stopped_by': outcome.stopped_by, 'realtime': outcome.realtime,
        'ended_unix_ns': outcome.ended_ns, 'stop_s': outcome.stop_s,
        'shm_removed': outcome.shm_removed,
        # per period on the wall clock, per step in lockstep
        'cpu_us_per_tick': {n: c / max(plan.steps if plan.lockstep else outcome.run_s * plan.rate_hz, 1.0) * 1e6
                            for n, c in outcome.cpu_run_s.items()},
        'params_file': str(plan.params_file), 'bag': str(plan.bag),
    }
    msgs = messages(outcome, plan.exclude_topics)
    checked = [m for m in msgs.values() if m['lost'] is not None]
    summary['messages'] = msgs
    summary['foreign'] = foreign(outcome)
    summary['state_source'] = outcome.state_source or plan.config['predictor_controller'].get('state_source')
    for topic, c in summary['foreign']['by_topic'].items():  # the recorded count, split where the watch counted
        if topic in msgs:
            msgs[topic]['by_writer'] = {'source': c['source'], 'foreign': c['foreign']}
    summary['lossless'] = bool(checked) and all(m['lost'] == 0 for m in checked) and outcome.recorder_ok
    reports = outcome.node_reports
    summary['dropped'] = {n: {k: reports[n].get('counters', {}).get(k) for k in keys}
                          for n, keys in _DROPS.items() if n in reports}
    try:
        bag = open_bag(plan.bag)
    except Exception as exc:  # noqa: BLE001 - a run that died early may have no readable bag
        summary['bag_error'] = f'{type(exc).__name__}: {exc}'
        return summary
    info = bag_info(bag)
    summary['bag_info'] = {'messages': info['message_count'], 'truncated': info['truncated'],
                           'bytes': sum(f['size'] for f in info['files']),
                           'metadata_yaml': (plan.bag / 'metadata.yaml').is_file()}
    diag = diagnostics_by_node(bag)
    summary['timing'] = timing(diag)
    summary['machine'] = machine(outcome, diag)
    if not plan.lockstep:  # log times mean nothing in lockstep
        summary.update(stalls(bag, ended=outcome.status != 'completed'))
    summary['applied_delay'] = {'configured_ms': relay['delay'] * 1e3, 'relay_diagnostics': relay_delay(diag)}
    if plan.lockstep:
        try:
            summary['applied_delay']['lockstep_shift'] = lockstep_shift(bag, plan.rate_hz)
        except Exception as exc:  # noqa: BLE001 - a bag cut short by a failure
            summary['applied_delay']['lockstep_shift'] = {'error': f'{type(exc).__name__}: {exc}'}
    try:
        data, source = _analysis(plan.bag)
    except Exception as exc:  # noqa: BLE001 - e.g. no reference recorded before a node died
        summary['metrics_error'] = f'{type(exc).__name__}: {exc}'
        return summary
    summary['metrics_from'] = source
    summary['error_deg'] = {'rms': data['error']['rms_deg'], 'max': data['error']['max_deg'],
                            'matching': data['error'].get('matching')}
    summary['peak_torque'] = {'command': data['torque']['peak_command'], 'applied': data['torque']['peak_applied']}
    if not plan.lockstep:  # from log times: wall clock only (see lockstep_shift)
        measured = data.get('measured_delay', {})
        summary['applied_delay']['measured'] = measured
        agree = delay_agreement(summary['applied_delay']['relay_diagnostics'], measured.get('per_command'))
        if agree is not None:
            summary['applied_delay']['agreement'] = agree
    summary['timing']['stamps_ms'] = data.get('timing_ms', {})
    return summary


def _f(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '-'
    return f'{v:.{digits}f}' if isinstance(v, float) else str(v)


def format_text(s: dict[str, Any]) -> str:
    """The summary as a few readable lines."""
    assumes = ('starts at' if s.get('delay_estimation') == 'auto' else 'assumes')
    estimated = ' and follows the delay estimated online' if s.get('delay_estimation') == 'auto' else ''
    head = (f'run {s["status"].upper()}: {s["controller"]}, delay {s["delay_ms"]:g} ms, predictor {assumes} '
            f'{s["tau_hat_ms"]:g} ms{estimated}, {s["duration_s"]:g} s, {s["clock"]} clock, plant {s["plant"]}, '
            f'processes {s.get("processes", "one" if s["single_process"] else "node")}')
    lines = [head]
    if s['reason']:
        lines.append(f'  reason          {s["failed_node"] + ": " if s["failed_node"] else ""}{s["reason"]}')
    if s.get('stopped_by'):  # how long ending it took, and how each process went
        lines.append(f'  stopped         in {s["stop_s"]:.2f} s: '
                     + ', '.join(f'{n} {how}' for n, how in s['stopped_by'].items()))
    end = s.get('stall_before_end')
    if end and end['ms'] >= STALL_MS:
        lines.append(f'  after a stall   the run ended {end["to_last_s"]:.2f} s after {end["ms"]:.0f} ms without a '
                     f'joint state (from t = {end["start_s"]:.2f} s): it followed a stall of the loop (where stalls '
                     'were measured, README, What stops a whole process, every one of 60 ms or more was the '
                     'machine\'s)')
    if 'error_deg' in s:
        e, tq = s['error_deg'], s['peak_torque']
        lines.append(f'  RMS error       link1 {_f(e["rms"][0])} deg   link2 {_f(e["rms"][1])} deg')
        lines.append(f'  max |error|     link1 {_f(e["max"][0])} deg   link2 {_f(e["max"][1])} deg')
        pc = tq['command'] or [None, None]
        lines.append(f'  peak |torque|   commanded {_f(pc[0], 3)} / {_f(pc[1], 3)} N m, applied '
                     f'{_f(tq["applied"][0], 3)} / {_f(tq["applied"][1], 3)} N m')
    elif 'metrics_error' in s:
        lines.append(f'  metrics         not computed: {s["metrics_error"]}')
    ad = s.get('applied_delay', {})
    parts = []
    rd = ad.get('relay_diagnostics')
    if rd:
        parts.append(f'relay (diagnostics) mean {_f(rd["mean_ms"], 3)}, p99 {_f(rd["p99_ms"], 3)}, '
                     f'max {_f(rd["max_ms"], 3)} ms')
    measured = ad.get('measured') or {}
    for key, what in (('relay', 'command -> relay output'), ('total', 'command -> applied effort')):
        est = measured.get(key)
        if est:
            parts.append(f'measured {what} {_f(est["ms"], 3)} ms')
        elif key in (measured.get('unmeasurable') or {}):
            parts.append(f'{what} not measured: {measured["unmeasurable"][key]}')
    arm = measured.get('per_command')
    if arm:
        parts.append(f'command age at the arm (bag stamps) p50 {_f(arm["p50_ms"], 1)}, p99 {_f(arm["p99_ms"], 1)}, '
                     f'max {_f(arm["max_ms"], 1)} ms')
    shift = ad.get('lockstep_shift')
    if shift and shift.get('ms') is not None:
        parts.append(f'measured shift command -> relay output {shift["samples"]} samples = {_f(shift["ms"], 3)} ms'
                     + ('' if shift.get('effort_matches') is None else
                        f', applied effort {"matches" if shift["effort_matches"] else "DIFFERS"}'))
    if parts:
        lines.append('  delay applied   ' + '; '.join(parts))
    if ad.get('agreement'):
        lines.append(f'  relay vs arm    {ad["agreement"]["verdict"]}')
    cpu = s.get('cpu_us_per_tick') or {}
    if cpu and s['clock'] == 'lockstep':
        lines.append('  CPU per step    ' + ', '.join(f'{n} {v:.0f} us' for n, v in cpu.items()))
    elif cpu:
        lines.append('  CPU per tick    ' + ', '.join(f'{n} {v:.0f} us' for n, v in cpu.items())
                     + f' (all: {sum(cpu.values()) * s["rate_hz"] * 1e-6:.2f} cores)')
    if mc := s.get('machine'):
        lines.append(f'  machine         {mc["cpus"]} CPUs over {mc["span_s"]:.1f} s: this run '
                     f'{_f(mc["run_cores"], 2)} cores, other processes {_f(mc["other_cores"], 2)}, {steal_text(mc)}')
    rt = s.get('realtime') or {}
    if rt:
        lines.append('  real time       ' + realtime_text(rt))
    tm = s.get('timing', {})
    tparts = [f'{n} {_f(d["loop_rate_hz"], 1)} Hz, p99 {_f(d["period_p99_ms"], 3)} ms, '
              f'missed {_f(d["missed_deadlines"], 0)}, tick {_f(d.get("execution_time_us"), 0)} us'
              for n, d in tm.items() if n != 'stamps_ms']
    if tparts:
        lines.append('  loop timing     ' + '; '.join(tparts))
    if late := s.get('behind'):
        lines.append(f'  behind          {late["verdict"]}')
    if st := s.get('stall'):
        lines.append(f'  longest stall   {st["ms"]:.1f} ms without a joint state (recorder log times), from '
                     f't = {st["start_s"]:.2f} s')
    js = (tm.get('stamps_ms') or {}).get('joint_states_stamps')
    if js:
        lines.append(f'  state stamps    interval p50 {_f(js["p50"], 3)} ms, p99 {_f(js["p99"], 3)} ms, '
                     f'max {_f(js["max"], 3)} ms')
    msgs = s.get('messages', {})
    if msgs:
        text = ', '.join(f'{t} not recorded (--exclude-topics)' if m.get('excluded') else
                         f'{t} {m["recorded"]}/{_f(m["published"])}' for t, m in msgs.items())
        lines.append(f'  recorded/published  {text}: ' + ('no message lost' if s['lossless'] else 'LOSS'))
    fo = s.get('foreign') or {}
    for f in fo.get('publishers', []):
        lines.append(f'  FOREIGN         {f["node"]} (gid {f["gid"]}) published on {f["topic"]} (expected '
                     f'{f["expected"]}), found {f["found_s"]:.2f} s into the run: {_f(f["messages"])} messages counted')
    if fo.get('refused'):
        lines.append('  refused         ' + '; '.join(f'{n}: ' + ', '.join(f'{k} {v}' for k, v in d.items())
                                                    for n, d in fo['refused'].items()))
    drops = s.get('dropped', {})
    if drops:
        lines.append('  dropped         ' + '; '.join(
            f'{n}: ' + ', '.join(f'{k} {v}' for k, v in d.items()) for n, d in drops.items()))
    bi = s.get('bag_info')
    if bi:
        lines.append(f'  bag             {s["bag"]} ({bi["messages"]} messages, {bi["bytes"] / 1e6:.2f} MB'
                     f'{", TRUNCATED" if bi["truncated"] else ""})')
    elif 'bag_error' in s:
        lines.append(f'  bag             {s["bag"]}: {s["bag_error"]}')
    return '\n'.join(lines)


def write(summary: dict[str, Any], out: Path) -> Path:
    """Write ``<out>/summary.json``."""
    path = out / 'summary.json'
    path.write_text(json.dumps(_plain(summary), indent=2, default=_json_default, allow_nan=False), encoding='utf-8')
    return path


def _plain(value: Any) -> Any:
    """NaN and infinities as ``null``: strict JSON, readable by every tool."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def figures(plan: RunPlan) -> list[Path]:
    """Tracking error and torque per link (figures.plot_runs) beside the bag."""
    from delay_control import figures as figs  # noqa: PLC0415 -- the 'bag' extra
    from delay_control.bag import open_bag  # noqa: PLC0415 -- the 'bag' extra

    s = series(open_bag(plan.bag), list(plan.config['plant_sim']['joint_names']))
    c = plan.config['predictor_controller']['controller']
    title = f'{c}, {plan.config["delay_relay"]["delay"] * 1e3:g} ms, {plan.clock}'
    return figs.plot_runs([{'label': c, **s}], plan.out / 'run.png', title=title)
