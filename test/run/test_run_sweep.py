"""``sweep --table 2 --through-ros``: every cell through the ROS stack equals the offline core."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from delay_control import configs, params
from delay_control.core.experiments import table_cells
from delay_control.core.sensing import Sensing
from delay_control.run.ros_table import cell_plan, key_label

from run_procs import ROOT, kill_runs


def test_table2_through_ros_equals_the_offline_core(tmp_path: Path) -> None:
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
        assert row['gain_set'] == 'table' and row['gains'] == {
            g: list(v) for g, v in cell.experiment.controller.gains.items()}
        assert row['paper_rms_deg'] == list(cell.paper_rms)  # the row is the cell's ...
        np.testing.assert_allclose(row['ros_rms_deg'], row['offline_rms_deg'], rtol=1e-9, err_msg=str(row))
        assert (tmp_path / 'bags').joinpath(row['bag']).is_dir()
    # ... and the cells carry the paper's Table 2 (PD+CTR, B scaled), as printed in the paper
    paper = {(r['controller'], r['key']): r['paper_rms_deg'] for r in rows}
    assert paper[('pd_ctr', 0.0)] == [1.172, 1.005] and paper[('pd_ctr', -75.0)] == [2.948, 1.331]
    # one bag per cell, and the table on stdout beside the paper's numbers
    assert len({r['bag'] for r in rows}) == len(cells)
    assert 'paper RMS' in proc.stdout and proc.stdout.count('completed') == len(cells)
    # progress: on stderr only (not a terminal: whole lines), the cell table at the end on stdout
    progress = [line for line in proc.stderr.splitlines() if line.startswith('sweep table 2 through ROS: ')]
    assert progress and progress[-1].startswith(f'sweep table 2 through ROS: {len(cells)}/{len(cells)} cells (100 %)')
    assert 'problems 0' in progress[-1] and '\r' not in proc.stderr and 'cells (' not in proc.stdout
    assert proc.stdout.splitlines()[0].split() == ['controller', 'key', '|', 'paper', 'RMS', 'l1,', 'l2', '|',
                                                   'offline', 'RMS', 'l1,', 'l2', '|', 'ROS', 'RMS', 'l1,', 'l2',
                                                   '|', 'status']


def test_table3_minus_100_row_is_labelled_by_the_controller_it_runs() -> None:
    """As the offline table: the -100 % row runs the traditional controller with its Table 1 gains."""
    cells = table_cells(3, configs.table_base(3))
    labels = {(c.controller, c.key): key_label(c, c.experiment) for c in cells}
    assert labels[('pid_ctr', -100)] == '-100 (PID: Table 1 gains)'
    assert labels[('pd_ctr', -100)] == '-100 (PD: Table 1 gains)'
    assert all(label == f'{key:+g}' for (_, key), label in labels.items() if key != -100)


def test_a_cell_with_the_sensing_model_runs_it_in_the_plant_node_and_offline(tmp_path: Path) -> None:
    """--through-ros --sensing: the plant node's sensing.* say the model, and the offline experiment is theirs."""
    model = Sensing(enabled=True, velocity_filter=0.002, torque_noise=(0.1, 0.01), seed=3)
    cell = table_cells(2, configs.table_base(2))[0]
    plan, exp = cell_plan(2, cell, tmp_path, duration=0.5, clock='lockstep', single_process=True, sensing=model)
    assert exp.sensing == model and params.experiment(plan.config).sensing == model
    plant = params.config_values(plan.config, 'plant_sim')
    assert plant['sensing.enabled'] is True and plant['sensing.torque_noise'] == [0.1, 0.01]
    plan, exp = cell_plan(2, cell, tmp_path / 'off', duration=0.5, clock='lockstep', single_process=True)
    assert not exp.sensing.enabled and not params.experiment(plan.config).sensing.enabled


def test_every_gain_set_translates_into_node_parameters_exactly(tmp_path: Path) -> None:
    """sweep --through-ros --gains: each cell's plan carries the gains that cell runs with, whichever set."""
    for gains in ('table', 'nominal', 'table3_low_alpha.yaml'):
        for cell in table_cells(3, configs.table_base(3, gains)):
            plan, exp = cell_plan(3, cell, tmp_path, duration=0.5, clock='lockstep', single_process=True)
            assert params.experiment(plan.config).controller.gains == exp.controller.gains == \
                cell.experiment.controller.gains, (gains, cell.key)
