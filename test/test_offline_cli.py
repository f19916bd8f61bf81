"""The delay-control command line, in process."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from delay_control import configs
from delay_control.cli import main
from delay_control.core.experiments import paper_tables
from delay_control.tables import runs as table_runs


def test_sim_json_is_the_documented_row(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['sim', '--controller', 'pd_ctr', '--delay', '0.05', '--duration', '2', '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    (row,) = doc['rows']
    assert row['controller'] == 'pd_ctr' and row['delay_ms'] == 50 and row['assumed_delay_ms'] == 50
    assert len(row['rms_deg']) == len(row['max_deg']) == len(row['peak_torque']) == 2
    assert row['aborted'] is False and row['aborted_at'] is None
    assert set(row['gains']) == {'kb', 'alpha'}


def test_sim_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['sim', '--controller', 'pid', '--delay', '0.01', '--duration', '1']) == 0
    out = capsys.readouterr().out
    assert 'controller pid, delay 10 ms' in out and 'RMS error' in out


def test_sweep_table2_writes_json_and_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js, cs = tmp_path / 't2.json', tmp_path / 't2.csv'
    assert main(['sweep', '--table', '2', '--json', str(js), '--csv', str(cs)]) == 0
    out = capsys.readouterr().out
    assert out.startswith('Table 2') and '(1.172)' in out  # the paper's number beside ours
    rows = json.loads(js.read_text())['rows']
    assert [r['b_scale_percent'] for r in rows] == paper_tables()['table2']['percent_change']
    assert all(r['controller'] == 'pd_ctr' and r['delay_ms'] == 100 for r in rows)
    with cs.open() as f:
        lines = list(csv.DictReader(f))
    assert len(lines) == len(rows) and float(lines[0]['rms_deg_1']) == pytest.approx(rows[0]['rms_deg'][0])


def test_sweep_table1_has_every_cell(tmp_path: Path) -> None:
    js = tmp_path / 't1.json'
    assert main(['sweep', '--table', '1', '--json', str(js)]) == 0
    rows = json.loads(js.read_text())['rows']
    assert len(rows) == 28
    assert {(r['controller'], r['delay_ms']) for r in rows} == {
        (k, d) for k in ('pid', 'pid_ctr', 'pd', 'pd_ctr') for d in configs.table1_delays_ms()
    }
    assert all(r['ok'] for r in rows), [(r['controller'], r['delay_ms']) for r in rows if not r['ok']]


@pytest.mark.parametrize(
    ('content', 'needle'),
    [
        ('predictor_controller:\n  ros__parameters:\n    controller: lqr\n', 'controller'),
        ('delay_relay:\n  ros__parameters:\n    delay: -0.1\n', 'delay'),
        ('predictor_controller:\n  ros__parameters:\n    asumed_delay: 0.1\n', "unknown parameter 'asumed_delay'"),
        ('plant_sim:\n  ros__parameters:\n    fd: [1.0]\n', 'fd'),
        ('controler:\n  ros__parameters: {}\n', "unknown node 'controler'"),
        ('just text\n', 'not a ROS parameter file'),
    ],
)
def test_bad_config_is_refused_with_its_name(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str,
                                            needle: str) -> None:
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    assert main(['sim', '--config', str(path)]) == 2
    err = capsys.readouterr().err
    assert needle in err and 'Traceback' not in err


def test_bad_flags(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['sim', '--delay', '-1']) == 2
    assert 'delay' in capsys.readouterr().err
    assert main(['sim', '--config', '/nonexistent.yaml']) == 2
    assert 'does not exist' in capsys.readouterr().err


def test_sweep_table3_shows_both_readings_both_gain_sets_and_the_shape(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    js = tmp_path / 't3.json'
    assert main(['sweep', '--table', '3', '--json', str(js), '--figures', str(tmp_path / 'fig')]) == 0
    out = capsys.readouterr().out
    assert '-100 (PID, PD: Table 1 gains)' in out and '-100 (CTR law, tau_hat = 0)' in out
    assert "Table 1's 100 ms gains" in out and 'failed: PD+CTR +20 at ' in out  # the nominal set fails cells
    assert out.count('rank correlation >= 0.7 in every column') == 2
    rows = json.loads(js.read_text())['rows']
    assert all(r['gain_set'] == 'table' and r['sensing'] is False for r in rows)
    trad = [r for r in rows if r['key'] == -100 and not r['variant']]
    assert sorted((r['column'], r['controller']) for r in trad) == [('pd_ctr', 'pd'), ('pid_ctr', 'pid')]
    # the traditional rows run with their Table 1 gains, as the paper's -100 % row
    t1 = configs.load(configs.table_config(1, 100))['predictor_controller']
    assert {r['controller']: r['gains']['ka' if r['controller'] == 'pid' else 'kb'] for r in trad} == {
        'pid': t1['pid.ka'], 'pd': t1['pd.kb']}
    for name in ('table1_100ms_error.png', 'table1_100ms_torque.png', 'table3_rms.png'):
        assert (tmp_path / 'fig' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n', name


def test_sweep_with_the_sensing_model_prints_it_beside_the_ideal_plant(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    js = tmp_path / 't1s.json'
    assert main(['sweep', '--table', '1', '--sensing', '--velocity-filter', '0.002', '--json', str(js)]) == 0
    out = capsys.readouterr().out
    assert "sensing model on (ours with it / the ideal plant (paper)): {'counts_per_rev': 614400.0" in out
    rows = json.loads(js.read_text())['rows']
    assert all(r['sensing']['velocity_filter'] == 0.002 for r in rows)
    assert main(['sweep', '--table', '1', '--torque-noise', '1', '1']) == 2  # needs --sensing


def test_sweep_progress_goes_to_stderr_and_quiet_silences_it(capsys: pytest.CaptureFixture[str]) -> None:
    cells = len(paper_tables()['table2']['percent_change'])
    assert main(['sweep', '--table', '2']) == 0
    loud = capsys.readouterr()
    progress = [line for line in loud.err.splitlines() if line.startswith('sweep table 2: ')]
    assert progress and progress[-1].startswith(f'sweep table 2: {2 * cells}/{2 * cells} cells (100 %)')  # 2 gain sets
    assert '\r' not in loud.err and 'sweep table' not in loud.out and loud.out.startswith('Table 2')
    assert main(['sweep', '--table', '2', '--quiet']) == 0
    quiet = capsys.readouterr()
    assert quiet.err == '' and quiet.out == loud.out


def test_tune_progress_goes_to_stderr_and_quiet_silences_it(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ['tune', '--table', '1', '--delays', '1', '--controllers', 'pd', '--rounds', '1']
    main(argv)
    loud = capsys.readouterr()
    rows = json.loads(loud.out)['rows']  # stdout is the JSON alone
    lines = loud.err.splitlines()
    assert lines and all(line.startswith('tune: ') and 'tuning pd at 1 ms, best ' in line for line in lines)
    n = rows[0]['evaluated_runs']
    assert lines[-1].startswith(f'tune: {n / 1000:.3g}k runs, ' if n >= 1000 else f'tune: {n} runs, ')
    assert lines[-1].endswith(f'best {rows[0]["score_deg"]:.4f} deg')
    main([*argv, '--quiet'])
    quiet = capsys.readouterr()
    assert quiet.err == '' and quiet.out == loud.out


def test_the_installed_console_script_and_python_m_run_the_same_command(tmp_path: Path) -> None:
    """The wheel carries the cli package: ``delay-control`` (setup.py's entry point) and ``python -m`` both work."""
    script = Path(sys.executable).parent / 'delay-control'
    if not script.exists():
        pytest.skip("the package is not installed in this interpreter's prefix")
    argv = ['sim', '--controller', 'pd', '--delay', '0.02', '--duration', '0.5', '--json']
    outs = [subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False)
            for cmd in ([str(script), *argv], [sys.executable, '-m', 'delay_control.cli', *argv])]
    for proc in outs:
        assert proc.returncode == 0, proc.stderr
    rows = [json.loads(proc.stdout)['rows'] for proc in outs]
    assert rows[0] == rows[1] and rows[0][0]['controller'] == 'pd' and rows[0][0]['delay_ms'] == 20
    bad = subprocess.run([str(script), 'sim', '--delay', '-1'], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120, check=False)
    assert bad.returncode == 2 and bad.stderr.startswith('delay-control sim: error: ') and 'Traceback' not in bad.stderr


def _without(module: str, *argv: str) -> subprocess.CompletedProcess[str]:
    """``delay-control ARGV`` in a Python where importing ``module`` fails, as on a machine without it."""
    code = (f'import sys; sys.modules[{module!r}] = None; from delay_control.cli import main; '
            f'sys.exit(main({list(argv)!r}))')
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120, check=False)


@pytest.mark.parametrize(('module', 'argv', 'hint'), [
    ('mcap', ('bag', 'info', 'no_such_bag'), "the 'bag' extra"),
    ('rosbags', ('report', 'no_such_bag'), "the 'bag' extra"),
    ('rclpy', ('run', '--duration', '1'), 'ROS 2 Jazzy'),
])
def test_a_missing_optional_dependency_is_one_line_and_exit_2(module: str, argv: tuple[str, ...], hint: str) -> None:
    proc = _without(module, *argv)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f'{module} is not installed' in lines[0] and hint in lines[0], proc.stderr
    assert lines[0].startswith(f'delay-control {argv[0]}: error: ')


def test_a_missing_module_of_our_own_is_a_bug_and_keeps_its_traceback() -> None:
    proc = _without('delay_control.analysis.report', 'report', 'no_such_bag')
    assert proc.returncode == 1 and 'Traceback' in proc.stderr, proc.stderr


def test_ctrl_c_stops_a_long_command_cleanly_even_when_the_parent_ignored_sigint(tmp_path: Path) -> None:
    # A shell starts a background job with SIGINT ignored, and Python keeps that; the CLI must not.
    # tune runs its batches on the kernels' thread pool: the interrupt must wait for the runs in flight
    # (they write into arrays the interrupt frees), not crash.
    err = tmp_path / 'err.txt'
    with open(err, 'wb') as out:
        proc = subprocess.Popen([sys.executable, '-m', 'delay_control.cli', 'tune', '--default'],
                                stdout=subprocess.DEVNULL, stderr=out, stdin=subprocess.DEVNULL,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        time.sleep(3.0)  # well into the batches
        assert proc.poll() is None, err.read_text()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130, err.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = err.read_text()
    assert 'delay-control tune: interrupted' in text and 'Traceback' not in text, text


def test_sweep_gains_file_runs_the_table_with_its_gains(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--gains FILE: the compensated cells take the file's gains, the -100 % row keeps Table 1's."""
    js = tmp_path / 't3.json'
    assert main(['sweep', '--table', '3', '--gains', 'table3_low_alpha.yaml', '--margins', '--json', str(js)]) == 0
    out = capsys.readouterr().out
    assert 'gains fixed for the whole table: the file ' in out and out.count('Gain margin per cell') == 3
    own = configs.load(configs.config_dir() / 'table3_low_alpha.yaml')['predictor_controller']
    rows = json.loads(js.read_text())['rows']
    assert {r['gain_set'] for r in rows} == {str(configs.config_dir() / 'table3_low_alpha.yaml')}
    for r in rows:
        if r['controller'] in ('pd_ctr', 'pid_ctr'):
            assert r['gains'] == {g: own[f'{r["controller"]}.{g}'] for g in r['gains']}, r
    # the file's header says what it is: every cell finishes, the nearest to instability at a margin of 1.2
    cells, _ = table_runs.run_table(3, gains='table3_low_alpha.yaml')
    own_cells = [c for c in cells if c.experiment.controller.kind.endswith('_ctr')]
    assert all(r['ok'] for r in rows)
    assert 1.1 < min(table_runs.gain_margins(own_cells)) < 1.3


@pytest.mark.parametrize(
    ('argv', 'needle'),
    [
        (['--table', '3', '--gains', 'no_such.yaml'], 'gains file no_such.yaml does not exist'),
        (['--table', '1', '--gains', 'table3_low_alpha.yaml'], 'a gains file applies to Tables 2 and 3'),
        (['--table', '3', '--gains', 'GAINS'], 'predictor_controller has no pid_ctr.ka, pid_ctr.alpha1'),
    ],
)
def test_a_bad_gains_file_is_refused_with_its_name(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   argv: list[str], needle: str) -> None:
    only_pd = tmp_path / 'only_pd.yaml'
    only_pd.write_text('predictor_controller:\n  ros__parameters:\n    pd_ctr:\n      kb: [20.0, 0.5]\n'
                       '      alpha: [10.0, 10.0]\n')
    argv = [str(only_pd) if a == 'GAINS' else a for a in argv]
    assert main(['sweep', *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and 'Traceback' not in err


def test_sim_with_the_delay_estimated_online(capsys: pytest.CaptureFixture[str]) -> None:
    """--assumed-delay auto: the predictor starts at the config's 50 ms and ends at the true 80 ms."""
    assert main(['sim', '--controller', 'pd_ctr', '--delay', '0.08', '--assumed-delay', 'auto', '--duration', '3',
                 '--json']) == 0
    (row,) = json.loads(capsys.readouterr().out)['rows']
    assert row['delay_estimation'] == 'auto' and row['assumed_delay_ms'] == 50 and row['tau_hat_final_ms'] == 80
    assert main(['sim', '--controller', 'pd_ctr', '--delay', '0.08', '--duration', '3', '--json']) == 0
    (fixed,) = json.loads(capsys.readouterr().out)['rows']
    assert fixed['delay_estimation'] == 'off' and fixed['tau_hat_final_ms'] is None
    with pytest.raises(SystemExit):
        main(['sim', '--assumed-delay', 'soon'])
    assert 'nor auto' in capsys.readouterr().err
    assert main(['sweep', '--table', '3', '--assumed-delay', '0.1']) == 2
    assert 'auto only' in capsys.readouterr().err
