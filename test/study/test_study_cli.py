"""study on the command line: rows as CSV, the summary along each axis, the progress line."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from delay_control.cli import main

pytest.importorskip('pyarrow')


def test_csv_rows_and_summary_agree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / 'spec.yaml'
    # at 200 ms, B 75 % low fails (README, "Studies"); 100 ms does not
    doc = {'name': 'two', 'config': 'table2.yaml', 'chunk_size': 3,
           'grid': {'delay': [0.1, 0.2], 'b_scale_percent': [-75.0, 0.0, 50.0]}}
    spec.write_text(yaml.safe_dump(doc, sort_keys=False))
    out, table = tmp_path / 'out', tmp_path / 'rows.csv'
    assert main(['study', str(spec), '--out', str(out), '--csv', str(table)]) == 0
    cap = capsys.readouterr()
    assert 'study two: 6/6 runs (100 %)' in cap.err and 'failed ' in cap.err  # progress: done/all, failed
    with table.open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r['run']) for r in rows] == list(range(6))
    assert [(float(r['delay_relay.delay']), float(r['predictor_controller.b_scale_percent'])) for r in rows] == [
        (d, b) for d in (0.1, 0.2) for b in (-75.0, 0.0, 50.0)]
    failed = [r for r in rows if r['failed'] == 'True']
    assert [(r['delay_relay.delay'], r['predictor_controller.b_scale_percent']) for r in failed] == [('0.2', '-75.0')]
    assert all(float(r['failed_at']) > 0 for r in failed) and all(r['failed_at'] == '' for r in rows if r not in failed)
    assert main(['study', 'summary', str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith('study two: 6 of 6 runs, 1 failed (16.7 %)')
    lines = text.splitlines()
    at = lines.index('delay_relay.delay:')
    assert lines[at + 2].split()[:3] == ['0.1', '3', '0.0%'] and lines[at + 3].split()[:3] == ['0.2', '3', '33.3%']
    # the median RMS of link 1 at 100 ms is the middle of the three rows
    mid = sorted(float(r['rms_deg_1']) for r in rows[:3])[1]
    assert lines[at + 2].split()[3].split('/')[1] == f'{mid:.4g}'


def test_summary_of_no_study_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['study', 'summary', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f'delay-control study: error: {tmp_path}: no manifest.json (not a study results directory)'
