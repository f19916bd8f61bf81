"""report on bags this project did not write: rosbags (version 9, MCAP), joints in any order, extra joints."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from analysis_bags import FMA, JS, JT, STORE, joint_state, multi_array, reference
from analysis_procs import Cli
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter

RAD2DEG = 180.0 / math.pi
T0 = 1_700_000_000_123_000_000
N = 1500  # 1.5 s of states at 1 kHz
#: The ``foreign`` fixture: the bag and the arrays written into it.
Foreign = tuple[Path, dict[str, np.ndarray]]


def _q(t: np.ndarray) -> np.ndarray:
    """The "true" joint angles (j1, j2) of the foreign arm."""
    return np.stack([0.3 * np.sin(2.0 * t), -0.2 * np.cos(1.3 * t)], axis=-1)


def _foreign_bag(path: Path) -> dict[str, np.ndarray]:
    """States at 1 kHz (order of names varies, a gripper joint); references at 250 Hz, 0.4 ms off."""
    ts = T0 + np.arange(N, dtype=np.int64) * 1_000_000
    rng = np.random.default_rng(7)
    q = _q((ts - T0) * 1e-9) + rng.normal(scale=1e-3, size=(N, 2))
    tr = T0 + 400_000 + np.arange(N // 4 + 1, dtype=np.int64) * 4_000_000
    qr = _q((tr - T0) * 1e-9)
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        cs = writer.add_connection('/arm/joint_states', JS, typestore=STORE)
        cr = writer.add_connection('/arm/setpoint', JT, typestore=STORE)
        r = 0

        def write_reference(r: int) -> None:
            names = ['j1', 'j2'] if r % 2 else ['j2', 'j1']
            vals = qr[r] if r % 2 else qr[r][::-1]
            writer.write(cr, int(tr[r]) + 50_000, reference(int(tr[r]), names, vals, [0, 0], [0, 0]))

        for i in range(N):
            while r < tr.size and tr[r] <= ts[i]:
                write_reference(r)
                r += 1
            if i % 3 == 0:
                names, pos = ['j2', 'gripper', 'j1'], [q[i, 1], 0.02, q[i, 0]]
            else:
                names, pos = ['j1', 'j2', 'gripper'], [q[i, 0], q[i, 1], 0.02]
            writer.write(cs, int(ts[i]) + 80_000, joint_state(int(ts[i]), names, pos, [0.0] * 3, [1.0, 2.0, 0.0]))
        for rest in range(r, tr.size):
            write_reference(rest)
    return {'ts': ts, 'q': q, 'tr': tr, 'qr': qr}


@pytest.fixture(scope='module')
def foreign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    path = tmp_path_factory.mktemp('foreign') / 'other_tool'
    return path, _foreign_bag(path)


def _expected(data: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, int]:
    # independent: np.interp of each joint's reference at the state stamps, inside the span only
    ts, tr = data['ts'], data['tr']
    inside = (ts >= tr[0]) & (ts <= tr[-1])
    x = (ts[inside] - T0).astype(float)
    e = np.stack([np.interp(x, (tr - T0).astype(float), data['qr'][:, j]) - data['q'][inside, j] for j in range(2)], 1)
    e *= RAD2DEG
    return np.sqrt(np.mean(e**2, axis=0)), np.max(np.abs(e), axis=0), int((~inside).sum())


def test_report_on_a_rosbags_bag(cli: Cli, foreign: Foreign, tmp_path: Path) -> None:
    path, data = foreign
    res = cli('report', path, '--out', tmp_path, '--format', 'json')
    assert res.code == 0, res.err
    (d,) = json.loads((tmp_path / 'report.json').read_text())['bags']
    # found by type: the only JointState and the only JointTrajectory topic
    assert d['topics']['joint_states'] == '/arm/joint_states' and d['topics']['reference'] == '/arm/setpoint'
    # the links are the reference's joint_names (no gripper), in the order they first appear
    assert d['joints'] == ['j2', 'j1'] and d['joints_from'] == 'reference'
    rms, mx, outside = _expected(data)
    np.testing.assert_allclose(d['error']['rms_deg'], rms[::-1], rtol=1e-9)
    np.testing.assert_allclose(d['error']['max_deg'], mx[::-1], rtol=1e-9)
    assert d['error']['outside'] == outside and d['error']['exact'] == 0
    assert d['error']['interpolated'] == N - outside
    assert not d['has_config'] and d['configured']['controller'] is None
    assert d['rate'].startswith('1000 Hz') and d['messages']['joint_states']['missing'] == 0
    assert 'note' in d['measured_delay']  # no command topic: nothing to measure
    np.testing.assert_allclose(d['torque']['peak_applied'], [2.0, 1.0])
    assert 'interpolated linearly' in cli('report', path, '--out', tmp_path / 'md', '--no-figures').out


def test_report_with_explicit_topics_and_joints(cli: Cli, foreign: Foreign, tmp_path: Path) -> None:
    path, data = foreign
    res = cli('report', path / 'other_tool.mcap', '--out', tmp_path, '--format', 'json', '--no-figures',
              '--joint-states-topic', 'arm/joint_states', '--reference-topic', '/arm/setpoint',
              '--joint-names', 'j1', 'j2')
    assert res.code == 0, res.err
    (d,) = json.loads((tmp_path / 'report.json').read_text())['bags']
    assert d['joints'] == ['j1', 'j2'] and d['joints_from'] == '--joint-names'
    rms, _, _ = _expected(data)
    np.testing.assert_allclose(d['error']['rms_deg'], rms, rtol=1e-9)

    bad = cli('report', path, '--joint-names', 'j1', 'gripper', '--no-figures', '--out', tmp_path)
    assert bad.code == 2 and 'gripper not in reference topic /arm/setpoint' in bad.err
    bad = cli('report', path, '--reference-topic', 'reference', '--no-figures', '--out', tmp_path)
    assert bad.code == 2 and "no reference topic 'reference'" in bad.err and '/arm/setpoint' in bad.err
    bad = cli('report', path, '--command-topic', 'effort', '--no-figures', '--out', tmp_path)
    assert bad.code == 2 and "no command topic 'effort'" in bad.err


# -- the issue's bag: JointState [joint2, gripper, joint1], JointTrajectory [joint1, joint2] ------------------

OFFSET_DEG = (0.3682, 0.1417)  # exact tracking error of joint1, joint2: the measured position lags by a constant
EFFORT = {'joint1': 5.0, 'joint2': -2.0, 'gripper': 0.5}  # constant, so no delay can be measured from it


def _issue_bag(path: Path, config: dict | None = None) -> None:
    """1 s at 1 kHz written by rosbags: states, references and commands at the same stamps."""
    ts = T0 + np.arange(1000, dtype=np.int64) * 1_000_000
    qd = _q((ts - T0) * 1e-9)
    q = qd - np.radians(OFFSET_DEG)
    cmd_order = (config or {}).get('predictor_controller', {}).get('joint_names', ['joint1', 'joint2'])
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        if config is not None:
            writer.set_custom_data('delay_control.config', json.dumps(config))
        cs = writer.add_connection('/joint_states', JS, typestore=STORE)
        cr = writer.add_connection('/reference', JT, typestore=STORE)
        cc = writer.add_connection('/effort_command', FMA, typestore=STORE)
        for i, t in enumerate(ts.tolist()):
            writer.write(cr, t, reference(t, ['joint1', 'joint2'], qd[i], [0, 0], [0, 0]))
            writer.write(cs, t, joint_state(t, ['joint2', 'gripper', 'joint1'], [q[i, 1], 0.01, q[i, 0]], [0.0] * 3,
                                            [EFFORT['joint2'], EFFORT['gripper'], EFFORT['joint1']]))
            writer.write(cc, t, multi_array([EFFORT[j] for j in cmd_order]))


def _report(cli: Cli, path: Path) -> dict:
    res = cli('report', path, '--format', 'json', '--quiet')
    assert res.code == 0, res.err
    (d,) = json.loads(res.out)['bags']
    return d


def test_links_are_the_references_joints_for_every_series(cli: Cli, tmp_path: Path) -> None:
    _issue_bag(tmp_path / 'issue')
    d = _report(cli, tmp_path / 'issue')
    assert d['joints'] == ['joint1', 'joint2'] and d['joints_from'] == 'reference'
    np.testing.assert_allclose(d['error']['rms_deg'], OFFSET_DEG, rtol=1e-9)
    np.testing.assert_allclose(d['error']['max_deg'], OFFSET_DEG, rtol=1e-9)
    # the command (no config: in the links' order) and the applied effort (by name) in the same order
    np.testing.assert_allclose(d['torque']['peak_command'], [5.0, 2.0])
    np.testing.assert_allclose(d['torque']['peak_applied'], [5.0, 2.0])
    # constant effort: the delay cannot be measured, and the report says why instead of a number
    md = d['measured_delay']
    assert md['total'] is None and 'constant' in md['unmeasurable']['total']
    text = cli('report', tmp_path / 'issue', '--quiet').out
    row = next(line for line in text.splitlines() if 'joint_states effort' in line)
    assert 'cannot be measured' in row and 'constant' in row and 'ms' not in row.split('|')[2]
    assert 'SEARCH LIMIT' not in text and '-1000' not in text


def test_command_columns_follow_the_stored_configuration(cli: Cli, tmp_path: Path) -> None:
    config = {'predictor_controller': {'joint_names': ['joint2', 'joint1']}}  # the controller's order
    _issue_bag(tmp_path / 'cfg', config)
    d = _report(cli, tmp_path / 'cfg')
    assert d['joints'] == ['joint1', 'joint2'] and d['joints_from'] == 'reference'  # the reference still wins
    np.testing.assert_allclose(d['error']['rms_deg'], OFFSET_DEG, rtol=1e-9)
    np.testing.assert_allclose(d['torque']['peak_command'], [5.0, 2.0])  # mapped by the config's names
    np.testing.assert_allclose(d['torque']['peak_applied'], [5.0, 2.0])


def test_no_joint_names_anywhere_is_one_clear_line(cli: Cli, tmp_path: Path) -> None:
    path = tmp_path / 'nameless'
    ts = T0 + np.arange(100, dtype=np.int64) * 1_000_000
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        cs = writer.add_connection('/joint_states', JS, typestore=STORE)
        cr = writer.add_connection('/reference', JT, typestore=STORE)
        for t in ts.tolist():
            writer.write(cr, t, reference(t, [], [0.1, 0.2], [0, 0], [0, 0]))
            writer.write(cs, t, joint_state(t, ['b', 'a'], [0.2, 0.1], [0, 0], [0, 0]))
    bad = cli('report', path)
    assert bad.code == 2 and 'no joint names' in bad.err and '--joint-names' in bad.err
    assert len(bad.err.strip().splitlines()) == 1 and 'Traceback' not in bad.err


def test_a_reference_without_joint_names_takes_the_configurations(
        cli: Cli, tmp_path: Path) -> None:
    # the reference's columns are in the configuration's joint_names order; states by name
    path = tmp_path / 'nameless_cfg'
    config = {'predictor_controller': {'joint_names': ['joint1', 'joint2']}}
    ts = T0 + np.arange(200, dtype=np.int64) * 1_000_000
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.set_custom_data('delay_control.config', json.dumps(config))
        cs = writer.add_connection('/joint_states', JS, typestore=STORE)
        cr = writer.add_connection('/reference', JT, typestore=STORE)
        for t in ts.tolist():
            writer.write(cr, t, reference(t, [], [0.1, 0.2], [0, 0], [0, 0]))
            qd = np.array([0.1, 0.2]) - np.radians(OFFSET_DEG)
            writer.write(cs, t, joint_state(t, ['joint2', 'joint1'], qd[::-1], [0, 0], [0, 0]))
    d = _report(cli, path)
    assert d['joints'] == ['joint1', 'joint2'] and d['joints_from'] == 'config'
    np.testing.assert_allclose(d['error']['rms_deg'], OFFSET_DEG, rtol=1e-9)
    bad = cli('report', path, '--joint-names', 'joint1', 'joint2', 'joint3')
    assert bad.code == 2 and 'names no joint and has 2 columns' in bad.err
