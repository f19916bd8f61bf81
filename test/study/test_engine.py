"""The study engine: the same rows embedded and on a 2-process LocalCluster, sweep's numbers, resume, worker death.

The cluster listens on 127.0.0.1 only and is closed at the end of the module (its worker processes with it).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from delay_control import configs
from delay_control.cli import main
from delay_control.core.experiments import paper_tables
from delay_control.core.simulate import simulate
from delay_control.core.tune import Grid, tune
from delay_control.study import engine, results
from delay_control.study import spec as study_spec
from delay_control.study.chunks import chunk_path
from delay_control.study.plan import SpecPlan
from delay_control.tables import runs as table_runs

distributed = pytest.importorskip('distributed')
REPO = Path(__file__).resolve().parents[2]

#: Monte Carlo over masses, friction and the sensing model's noise (seeded per run), on a grid of delays.
MC = {
    'name': 'mc', 'config': 'default.yaml', 'controllers': ['pd_ctr', 'pid_ctr'], 'duration': 1.0,
    'set': {'plant_sim.sensing.enabled': True, 'plant_sim.sensing.torque_noise': [0.5, 0.05]},
    'grid': {'delay': [0.02, 0.05]},
    'montecarlo': {'count': 6, 'seed': 11, 'draws': {
        'plant_sim.p1': {'dist': 'uniform', 'low': 3.0, 'high': 4.0},
        'plant_sim.fd[0]': {'dist': 'normal', 'mean': 5.3, 'std': 1.0, 'low': 3.0, 'high': 8.0}}},
    'chunk_size': 5,
}


@pytest.fixture(scope='module')
def cluster() -> Iterator[Any]:
    """Two worker processes of one thread each, on 127.0.0.1."""
    lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                                  dashboard_address='127.0.0.1:0')
    client = distributed.Client(lc)
    try:
        yield client
    finally:
        client.close()
        lc.close()


def _run(doc: dict[str, Any], out: Path, eng: engine.Engine) -> dict[str, np.ndarray]:
    spec = study_spec.from_dict(doc)
    todo = results.prepare(out, spec, resume=False)
    eng.run(SpecPlan.of(spec), todo, str(out))
    return results.read(out)


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert list(a) == list(b)
    for k in a:
        if a[k].dtype.kind == 'f':
            assert np.array_equal(a[k], b[k], equal_nan=True), k
        else:
            assert (a[k] == b[k]).all(), k


def test_embedded_and_a_local_cluster_give_bit_identical_rows(tmp_path: Path, cluster: Any) -> None:
    with engine.Engine() as eng:
        emb = _run(MC, tmp_path / 'embedded', eng)
    with engine.Engine(client=cluster) as eng:
        dist = _run(MC, tmp_path / 'cluster', eng)
    assert len(emb['run']) == 24 and list(emb['run']) == list(range(24))
    _same(emb, dist)
    # every run is its own seed's: the draws and the noise differ from run to run
    assert len(set(emb['seed'])) == 24 and len(set(emb['plant_sim.p1'])) == 24
    # and each row is the core's number for that run, simulated alone
    plan = SpecPlan.of(study_spec.from_dict(MC))
    _, _, exp = plan.experiments(13, 14)[0]
    alone = simulate(exp)[0]
    assert exp.sensing.enabled and exp.sensing.noisy and exp.arm.p1 == emb['plant_sim.p1'][13]
    assert (emb['rms_deg_1'][13], emb['rms_deg_2'][13]) == alone.rms_deg
    assert emb['peak_torque_2'][13] == alone.peak_torque[1]


def test_a_study_equals_sweep_table_2_on_its_cells(tmp_path: Path, cluster: Any) -> None:
    js = tmp_path / 't2.json'
    assert main(['sweep', '--table', '2', '--json', str(js), '--quiet']) == 0
    rows = json.loads(js.read_text())['rows']
    doc = {'config': str(configs.table_config(2)), 'controllers': ['pd_ctr'], 'margins': True,
           'grid': {'b_scale_percent': paper_tables()['table2']['percent_change']}, 'chunk_size': 4}
    with engine.Engine(client=cluster) as eng:
        got = _run(doc, tmp_path / 'study', eng)
    assert list(got['predictor_controller.b_scale_percent']) == [r['b_scale_percent'] for r in rows]
    assert [[a, b] for a, b in zip(got['rms_deg_1'], got['rms_deg_2'])] == [r['rms_deg'] for r in rows]
    assert [[a, b] for a, b in zip(got['max_deg_1'], got['max_deg_2'])] == [r['max_deg'] for r in rows]
    assert list(got['failed']) == [not r['ok'] for r in rows]
    # and the gain margins sweep --margins prints for the table
    cells, _ = table_runs.run_table(2)
    assert list(got['gain_margin']) == table_runs.gain_margins(cells)


def test_tune_on_the_cluster_chooses_what_it_chooses_in_process(cluster: Any) -> None:
    base = replace(configs.table_base(1)('pd_ctr', 0.05), duration=3.0)
    grid = Grid(k=((20.0, 80.0, 320.0), (2.0, 8.0, 32.0)), alpha=(2.0, 8.0), ratios=(0.1,))
    here = tune(base, grid=grid, rounds=1)
    with engine.Engine(client=cluster) as eng:
        there = tune(base, grid=grid, rounds=1, run=lambda exps: eng.simulate(exps, chunk_size=5))
    assert there.admissible and (there.gains, there.score, there.evaluated) == (here.gains, here.score, here.evaluated)


def test_the_core_the_tables_and_the_cli_import_neither_dask_nor_pyarrow() -> None:
    code = ('import sys; import delay_control.cli.app, delay_control.tables.runs, delay_control.tables.tuning; '
            'bad = [m for m in ("dask", "distributed", "pyarrow") if m in sys.modules]; assert not bad, bad')
    subprocess.run([sys.executable, '-c', code], cwd=REPO, check=True)


def _write_spec(tmp_path: Path, doc: dict[str, Any]) -> Path:
    path = tmp_path / 'spec.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


def test_ctrl_c_keeps_finished_chunks_exits_130_and_resume_completes(tmp_path: Path) -> None:
    doc = {**MC, 'duration': 2.0, 'chunk_size': 2, 'montecarlo': {**MC['montecarlo'], 'count': 25}}
    spec_path = _write_spec(tmp_path, doc)
    out = tmp_path / 'out'
    env = {**os.environ, 'PYTHONPATH': str(REPO)}
    proc = subprocess.Popen([sys.executable, '-m', 'delay_control.cli', 'study', str(spec_path), '--out', str(out)],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not list((out / 'chunks').glob('chunk-*.parquet')) and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    spec = study_spec.from_dict(doc, base_dir=tmp_path)
    kept = spec.chunks - len(results.remaining(out, spec.chunks))
    assert 0 < kept < spec.chunks, err
    assert f'{kept} of {spec.chunks} chunks are written' in err
    # a changed spec is refused, the unchanged one completes
    changed = _write_spec(tmp_path, {**doc, 'duration': 1.5})
    assert main(['study', str(changed), '--out', str(out), '--resume', '--quiet']) == 2
    spec_path = _write_spec(tmp_path, doc)
    assert main(['study', str(spec_path), '--out', str(out), '--quiet']) == 2  # exists: needs --resume
    assert main(['study', str(spec_path), '--out', str(out), '--resume', '--quiet']) == 0
    resumed = results.read(out)
    with engine.Engine() as eng:
        fresh = _run(yaml.safe_load(spec_path.read_text()), tmp_path / 'fresh', eng)
    _same(resumed, fresh)


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(engine, 'CONNECT_TIMEOUT', 1.0)
    spec_path = _write_spec(tmp_path, MC)
    assert main(['study', str(spec_path), '--out', str(tmp_path / 'o'), '--scheduler', 'tcp://127.0.0.1:9']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith('delay-control study: error: cannot reach the Dask scheduler at tcp://127.0.0.1:9')


def test_a_scheduler_without_workers_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(engine, 'CONNECT_TIMEOUT', 1.0)
    lc = distributed.LocalCluster(n_workers=0, processes=True, host='127.0.0.1', dashboard_address='127.0.0.1:0')
    try:
        spec_path = _write_spec(tmp_path, MC)
        assert main(['study', str(spec_path), '--out', str(tmp_path / 'o'), '--scheduler', lc.scheduler_address]) == 2
    finally:
        lc.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f'delay-control study: error: the Dask scheduler at {lc.scheduler_address} has no workers '
                       f'(start some: dask worker {lc.scheduler_address})')


def test_a_killed_worker_s_chunk_runs_again_and_nothing_is_lost_or_doubled(tmp_path: Path, cluster: Any) -> None:
    doc = {**MC, 'duration': 30.0, 'chunk_size': 8, 'montecarlo': {**MC['montecarlo'], 'count': 16}}
    spec = study_spec.from_dict(doc)
    out = tmp_path / 'killed'
    todo = results.prepare(out, spec, resume=False)
    pid_of = cluster.run(os.getpid)  # worker address -> pid
    summaries: list[dict[str, Any]] = []
    failure: list[BaseException] = []

    def go() -> None:
        try:
            with engine.Engine(client=cluster) as eng:
                summaries.extend(eng.run(SpecPlan.of(spec), todo, str(out)))
        except BaseException as err:  # noqa: BLE001 -- reported by the test below
            failure.append(err)

    t = threading.Thread(target=go)
    t.start()
    deadline = time.monotonic() + 60
    while not list((out / 'chunks').glob('chunk-*.parquet')) and time.monotonic() < deadline:
        time.sleep(0.01)
    busy = [addr for addr, keys in cluster.processing().items() if keys]
    assert busy, 'no worker had a chunk running: the study ended before the kill'
    victim = pid_of[busy[0]]
    os.kill(victim, signal.SIGKILL)  # mid-chunk: that chunk's result is lost with the worker
    t.join(timeout=240)
    assert not t.is_alive() and not failure, failure
    assert sorted(s['chunk'] for s in summaries) == list(range(spec.chunks))
    assert all(chunk_path(out, c).is_file() for c in range(spec.chunks))
    got = results.read(out)
    assert list(got['run']) == list(range(spec.runs))  # each run once
    with engine.Engine() as eng:
        _same(got, _run(doc, tmp_path / 'ref', eng))
    # the nanny brought a worker back: the cluster has two again, the victim not among them
    deadline = time.monotonic() + 60
    while len(cluster.scheduler_info()['workers']) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert victim not in cluster.run(os.getpid).values()
