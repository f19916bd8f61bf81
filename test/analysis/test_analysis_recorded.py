"""report, replay and resim on a recorded run made from an offline lockstep-equivalent simulation."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from analysis_bags import FMA, JS, JT, RecordedRun, joint_state, multi_array, recorded_run, reference, run_config
from analysis_procs import Cli

from delay_control import cli as dc_cli
from delay_control import configs, params
from delay_control.analysis import metrics, replay, resim
from delay_control.analysis.recording import load_recording
from delay_control.bag import BagWriter
from delay_control.core.controllers import Controller

RAD2DEG = 180.0 / math.pi


def _report_json(cli: Cli, bags: list[Path], out: Path, *extra: object) -> dict:
    res = cli('report', *bags, '--out', out, '--format', 'json', *extra)
    assert res.code == 0, res.err
    return json.loads((out / 'report.json').read_text())


def test_report_matches_the_simulation(cli: Cli, run_bag: RecordedRun, tmp_path: Path) -> None:
    body = _report_json(cli, [run_bag.path], tmp_path / 'rep')
    (d,) = body['bags']
    # independent check: the error from the very arrays written into the bag
    e = (run_bag.q_ref - run_bag.q) * RAD2DEG
    rms = np.sqrt(np.mean(e**2, axis=0))
    mx = np.max(np.abs(e), axis=0)
    np.testing.assert_allclose(d['error']['rms_deg'], rms, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d['error']['max_deg'], mx, rtol=0, atol=1e-12)
    # and the simulator's own metrics
    res = run_bag.result
    np.testing.assert_allclose(d['error']['rms_deg'], res.rms_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d['error']['max_deg'], res.max_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d['torque']['peak_command'], res.peak_torque, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d['torque']['peak_applied'], np.max(np.abs(run_bag.effort), axis=0), atol=1e-12)
    assert d['error']['exact'] == 2000 and d['error']['interpolated'] == 0 and d['error']['outside'] == 0
    # the measured delay is the configured one (50 samples at 1 kHz), both ways
    assert d['configured']['delay_ms'] == pytest.approx(50.0) and d['configured']['controller'] == 'pd_ctr'
    md = d['measured_delay']
    assert abs(md['relay']['samples'] - run_bag.delay_samples) <= 1
    assert abs(md['total']['samples'] - run_bag.delay_samples) <= 1
    assert md['total']['ms'] == pytest.approx(50.0, abs=1.0)
    # lockstep timing: every interval is one period, nothing dropped
    for series in d['timing_ms'].values():
        assert series['p50'] == pytest.approx(1.0) and series['max'] == pytest.approx(1.0)
    for role, m in d['messages'].items():
        assert (m['received'], m['expected'], m['gaps'], m['missing']) == (2000, 2000, 0, 0), role
    assert not d['recovery']['truncated']
    assert (tmp_path / 'rep' / 'error.png').stat().st_size > 0 and (tmp_path / 'rep' / 'torque.png').exists()


def test_a_recorder_that_fell_behind_does_not_move_the_measured_delays(cli: Cli, tmp_path: Path) -> None:
    """Commands have only log times: logged up to 0.4 s late for a fifth of the run, they are put back by the states."""
    lag = np.zeros(2000, dtype=np.int64)
    lag[1200:1600] = np.linspace(400e6, 0, 400)  # stalled 0.4 s, then everything at once, as a busy machine did
    late = recorded_run(tmp_path / 'late', log_lag_ns=lag)
    (d,) = _report_json(cli, [late.path], tmp_path / 'rep')['bags']
    md = d['measured_delay']
    assert abs(md['total']['samples'] - late.delay_samples) <= 1, md
    assert abs(md['relay']['samples'] - late.delay_samples) <= 1, md
    # what the log times alone give (the run summary showed -19.6 ms for 50 once): far off
    rec = load_recording(late.path)
    u = rec.command_columns(rec.command)
    bare = metrics.estimate_delay(rec.command.log_time, u, rec.states.stamp - 1_000_000, rec.states.extra, 1e6, 0.5)
    assert abs(bare.samples - late.delay_samples) > 5, bare


def test_report_formats_and_side_by_side(cli: Cli, run_bag: RecordedRun, tmp_path: Path) -> None:
    cfg = configs.override(run_config(controller='pd', assumed_delay=0.01), 'delay_relay', delay=0.01)
    other = recorded_run(tmp_path / 'pd_10ms', cfg)
    out = tmp_path / 'md'
    res = cli('report', run_bag.path, other.path, '--out', out, '--svg')
    assert res.code == 0, res.err
    text = (out / 'report.md').read_text()
    assert text == res.out.split('written: ')[0]
    assert '## Comparison: RMS error (deg)' in text and 'PD+CTR link1' in text and 'PD link2' in text
    rows = [line for line in text.splitlines() if line.startswith('| 10 ') or line.startswith('| 50 ')]
    assert len(rows) == 4  # two delays, in the RMS and the max tables
    assert rows[0].startswith('| 10 ')  # sorted by delay
    assert (out / 'error.svg').read_text().lstrip().startswith('<?xml')
    assert (out / 'torque.svg').exists() and not (out / 'error.png').exists()

    res = cli('report', run_bag.path, other.path, '--out', tmp_path / 'csv', '--format', 'csv', '--no-figures')
    assert res.code == 0, res.err
    table = list(csv.DictReader(io.StringIO((tmp_path / 'csv' / 'report.csv').read_text())))
    assert [(r['bag'], r['joint']) for r in table] == [
        ('pd_ctr_50ms', 'joint1'), ('pd_ctr_50ms', 'joint2'), ('pd_10ms', 'joint1'), ('pd_10ms', 'joint2')]
    assert float(table[2]['rms_deg']) == pytest.approx(other.result.rms_deg[0], abs=1e-9)
    assert float(table[3]['measured_relay_delay_ms']) == pytest.approx(10.0, abs=1.0)
    body = _report_json(cli, [run_bag.path, other.path], tmp_path / 'j', '--no-figures')
    assert body['comparison']['delays'] == ['10', '50'] and body['comparison']['controllers'] == ['pd', 'pd_ctr']


def test_formats_go_to_stdout_and_files_only_with_out(cli: Cli, tmp_path: Path) -> None:
    run = recorded_run(tmp_path / 'short', run_config(duration=0.3))
    before = sorted(p.name for p in tmp_path.iterdir())
    res = cli('report', run.path, '--format', 'json')
    assert res.code == 0, res.err
    (d,) = json.loads(res.out)['bags']  # stdout is the JSON alone (pipeable into jq)
    assert d['name'] == 'short' and len(d['error']['rms_deg']) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written without --out
    res = cli('report', run.path, '--format', 'csv', '--quiet')
    rows = list(csv.DictReader(io.StringIO(res.out)))
    assert [r['joint'] for r in rows] == ['joint1', 'joint2'] and res.err == ''
    res = cli('report', run.path, '--format', 'json', '--out', tmp_path / 'rep', '--no-figures')
    assert json.loads(res.out) == json.loads((tmp_path / 'rep' / 'report.json').read_text())
    assert 'written: ' in res.err and 'written' not in res.out


def test_replay_reproduces_the_recorded_commands(cli: Cli, run_bag: RecordedRun, tmp_path: Path) -> None:
    rec = load_recording(run_bag.path, need=('joint_states', 'reference', 'command'), want=())
    res = replay.replay(rec)
    assert not res.override and res.lockstep
    assert res.max_abs_diff <= 1e-9
    np.testing.assert_array_equal(res.recorded, run_bag.u)
    assert (res.status == replay.COMPUTED).all()

    out = cli('replay', run_bag.path)
    assert out.code == 0, out.err
    # the simulator compiles law_step inside its loop, the node (and the replay) alone: a few ulp
    shown = float(re.search(r'max \|replayed - recorded\|: (\S+) N m', out.out).group(1))
    assert shown <= 1e-9 and shown == pytest.approx(res.max_abs_diff, rel=1e-2, abs=1e-300)

    # another controller: what it would have commanded on the same inputs
    out = cli('replay', run_bag.path, '--controller', 'pd', '--figure', tmp_path / 'pd.png')
    assert out.code == 0, out.err
    other = replay.replay(rec, controller='pd')
    assert other.override and other.spec.kind == 'pd'
    assert other.max_abs_diff > 1e-3 and min(other.rms_diff) > 0
    assert f'link1 {other.rms_diff[0]:.6g} N m' in out.out
    assert (tmp_path / 'pd.png').stat().st_size > 0


def test_replay_with_gains_file(cli: Cli, run_bag: RecordedRun, tmp_path: Path) -> None:
    gains = tmp_path / 'gains.yaml'
    gains.write_text('kb: [100.0, 5.0]\nalpha: [10.0, 10.0]\n')
    out = cli('replay', run_bag.path, '--gains', gains)
    assert out.code == 0, out.err
    assert 'kb [100.0, 5.0]' in out.out and 'override' in out.out
    params_file = tmp_path / 'params.yaml'
    configs.write(params_file, {'predictor_controller': {'pd_ctr.kb': [100.0, 5.0]}}, 'test gains')
    rec = load_recording(run_bag.path, need=('joint_states', 'reference', 'command'), want=())
    assert replay.replay(rec, gains=params_file).spec.gains['kb'] == (100.0, 5.0)
    gains.write_text('kp: [1.0, 2.0]\n')
    bad = cli('replay', run_bag.path, '--gains', gains)
    assert bad.code == 2 and 'kp' in bad.err and 'Traceback' not in bad.err


def test_replay_of_a_pid_ctr_run_uses_the_stamps(tmp_path: Path) -> None:
    # PID+CTR integrates over the time between stamps: the replay's clock is the stamps'
    run = recorded_run(tmp_path / 'pid_ctr', run_config(duration=1.0, controller='pid_ctr'))
    rec = load_recording(run.path, need=('joint_states', 'reference', 'command'), want=())
    res = replay.replay(rec)
    assert res.spec.kind == 'pid_ctr' and res.max_abs_diff <= 1e-9


def test_replay_reports_commands_that_differ(cli: Cli, tmp_path: Path) -> None:
    cfg = run_config(duration=0.5)
    lie = configs.override(cfg, 'predictor_controller', **{'pd_ctr.kb': [400.0, 3.0]})
    run = recorded_run(tmp_path / 'lie', cfg, stored_config=lie)
    out = cli('replay', run.path)
    assert out.code == 1
    assert 'commands differ from the recording' in out.err and 'Traceback' not in out.err


def test_resim_matches_the_recording(cli: Cli, run_bag: RecordedRun, tmp_path: Path) -> None:
    rec = load_recording(run_bag.path, need=('joint_states',), want=('reference',))
    res = resim.resimulate(rec)
    assert res.k.size == 2000 and res.left_out == 0
    diff, _ = res.max_position_diff
    assert max(diff) <= 1e-9
    (rr, rm), (sr, sm) = res.recorded_stats, res.sim_stats
    np.testing.assert_allclose(rr, sr, atol=1e-9)
    np.testing.assert_allclose(rm, sm, atol=1e-9)
    np.testing.assert_allclose(sr, run_bag.result.rms_deg, atol=1e-9)
    out = cli('resim', run_bag.path, '--figure', tmp_path / 'resim.svg')
    assert out.code == 0, out.err
    assert 'RMS error link1 (joint1)' in out.out and 'max |q_recorded - q_resim| link2' in out.out
    assert (tmp_path / 'resim.svg').stat().st_size > 0


def test_main_cli_has_the_bag_subcommands(run_bag: RecordedRun, capsys: pytest.CaptureFixture[str]) -> None:
    assert dc_cli.main(['bag', 'info', str(run_bag.path)]) == 0
    assert 'Topic information' in capsys.readouterr().out
    assert dc_cli.main(['report', str(run_bag.path / 'nope')]) == 2
    assert 'delay-control report: error:' in capsys.readouterr().err


def test_replay_of_a_timer_run_follows_the_node_rules(run_bag: RecordedRun, tmp_path: Path) -> None:
    """Wall-clock (timer) bag without step records: newest state and reference at each command, zeros before
    inputs, a fault (the zero enters the window, the laws restart from rest)."""
    cfg = configs.override(run_config(), 'experiment', clock='wall')
    cfg = configs.override(cfg, 'predictor_controller', trigger='timer', loop_delay=0.002)
    spec = params.controller_spec(cfg['predictor_controller'])  # the node's rule: tau_hat = 50 + 2 ms
    assert spec.assumed_delay == pytest.approx(0.052)
    n, t0 = 600, 1_700_000_000_000_000_000
    stamps = t0 + run_bag.stamps[:n]
    names = ['joint1', 'joint2']
    fault, twice = 300, 400
    expected = []  # (log time, command): an independent model of the node
    ctrl = Controller(spec, 0.001)
    with BagWriter(tmp_path / 'timer', config=cfg) as bag:
        bag.add_topic('joint_states', JS)
        bag.add_topic('reference', JT)
        bag.add_topic('effort_command', FMA)
        for j in range(3):  # the timer fires before any input: zero
            expected.append((t0 - 900_000 + j * 100_000, np.zeros(2)))
        for k in range(n):
            s = int(stamps[k])
            bag.write('joint_states', s + 100_000, joint_state(s, names, run_bag.q[k], run_bag.dq[k], [0, 0]))
            bag.write('reference', s + 150_000, reference(s, names, run_bag.q_ref[k], run_bag.dq_ref[k], [0, 0]))
            if k == fault:  # a stale input: the node commands zero without stepping; it enters the window
                expected.append((s + 400_000, np.zeros(2)))
                ctrl.hold(1, command=np.zeros(2))
                continue
            if k == fault + 1:
                ctrl.restart()  # resuming: the laws from rest, the window kept
            for extra in range(2 if k == twice else 1):  # a second tick on the same state
                u = ctrl.step((s - t0) * 1e-9, run_bag.q[k], run_bag.dq[k], run_bag.q_ref[k], run_bag.dq_ref[k])[0]
                expected.append((s + 400_000 + extra * 50_000, u.copy()))
        for log_ns, u in expected:
            bag.write('effort_command', log_ns, multi_array(u))
    rec = load_recording(tmp_path / 'timer', need=('joint_states', 'reference', 'command'), want=())
    res = replay.replay(rec)
    assert not res.lockstep and res.spec.assumed_delay == pytest.approx(0.052)
    assert res.max_abs_diff == 0.0  # the node's own arithmetic, bit for bit
    assert int((res.status == replay.NO_INPUT).sum()) == 3 and int((res.status == replay.FAULT_ZERO).sum()) == 1
    assert res.resets == 0 and 'no step records' in res.notes[0]
