"""``sweep --table 2 --through-ros``: every cell through the ROS stack equals the offline core."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from delay_control import configs
from delay_control.core.experiments import table_cells

from run_procs import ROOT, kill_runs


def test_table2_through_ros_equals_the_offline_core(tmp_path) -> None:
    rows_file = tmp_path / 'rows.json'
    try:
        proc = subprocess.run(
            [sys.executable, '-m', 'delay_control.cli', 'sweep', '--table', '2', '--through-ros', '--duration', '0.5',
             '--out', str(tmp_path / 'bags'), '--json', str(rows_file)],
            cwd=ROOT, capture_output=True, text=True, timeout=400, start_new_session=True)
    finally:
        kill_runs(tmp_path)  # nothing is left running, whatever happened
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = json.loads(rows_file.read_text())['rows']
    cells = table_cells(2, configs.table_base(2))
    assert [(r['controller'], r['key']) for r in rows] == [(c.controller, c.key) for c in cells]
    for row, cell in zip(rows, cells):
        assert row['status'] == 'completed' and row['lossless'] is True, row
        assert row['b_scale_percent'] == cell.experiment.controller.b_scale_percent
        assert row['paper_rms_deg'] == list(cell.paper_rms)
        np.testing.assert_allclose(row['ros_rms_deg'], row['offline_rms_deg'], rtol=1e-9, err_msg=str(row))
        assert (tmp_path / 'bags').joinpath(row['bag']).is_dir()
    # one bag per cell, and the table on stdout beside the paper's numbers
    assert len({r['bag'] for r in rows}) == len(cells)
    assert 'paper RMS' in proc.stdout and proc.stdout.count('completed') == len(cells)
