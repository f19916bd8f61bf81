"""Cut-short bags still report (saying how much was read back); bad inputs give one clear error each."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from analysis_bags import FMA, JS, RecordedRun, joint_state, multi_array, recorded_run, run_config
from analysis_procs import Cli, CliResult

from delay_control.bag import BagWriter, open_bag, serialize

RAD2DEG = 180.0 / math.pi


@pytest.fixture(scope='module')
def small_chunks(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    # small chunks, so that a cut file keeps many whole ones
    return recorded_run(tmp_path_factory.mktemp('cut') / 'whole', run_config(duration=1.0), chunk_size=16 << 10)


def _cut(run: RecordedRun, dest: Path, fraction: float) -> Path:
    shutil.copytree(run.path, dest)
    (dest / 'metadata.yaml').unlink()
    mcap = dest / f'{run.path.name}_0.mcap'
    with mcap.open('r+b') as f:
        f.truncate(int(mcap.stat().st_size * fraction))
    return dest


def test_truncated_bag_reports_what_it_recovered(cli: Cli, small_chunks: RecordedRun, tmp_path: Path) -> None:
    bag = _cut(small_chunks, tmp_path / 'cut', 0.6)
    res = cli('report', bag, '--out', tmp_path / 'rep', '--format', 'json')
    assert res.code == 0, res.err
    (d,) = json.loads((tmp_path / 'rep' / 'report.json').read_text())['bags']
    rec = d['recovery']
    assert rec['truncated'] and not rec['has_metadata_yaml']
    assert 0.8 < rec['fraction_valid'] < 1.0 and 1600 < rec['messages'] < 2600  # of the cut file, 60 % of the bag
    n = d['error']['samples'][0]
    assert 300 < n < 1000 and d['counts']['joint_states'] == n
    # the numbers are those of the states read back
    e = (small_chunks.q_ref[:n] - small_chunks.q[:n]) * RAD2DEG
    np.testing.assert_allclose(d['error']['rms_deg'], np.sqrt(np.mean(e**2, axis=0)), atol=1e-12)
    assert d['configured']['controller'] == 'pd_ctr'  # the configuration is the first record: still there
    text = cli('report', bag, '--out', tmp_path / 'md', '--no-figures').out
    assert 'TRUNCATED: read back' in text and 'no metadata.yaml' in text

    # bag info says so too; bag recover repairs it, and the report says it was repaired
    info = cli('bag', 'info', bag)
    assert info.code == 0 and 'TRUNCATED' in info.out and 'pd_ctr' in info.out
    fixed = cli('bag', 'recover', bag)
    assert fixed.code == 0 and 'rewritten' in fixed.out
    assert 'Status:            complete' in cli('bag', 'info', bag).out
    cli('report', bag, '--out', tmp_path / 'again', '--format', 'json', '--no-figures')
    (d2,) = json.loads((tmp_path / 'again' / 'report.json').read_text())['bags']
    assert not d2['recovery']['truncated'] and d2['recovery']['recovered_record']
    assert d2['error']['rms_deg'] == d['error']['rms_deg']
    info = cli('bag', 'info', bag, '--json')
    assert json.loads(info.out)['recovered'] is not None


def _assert_clean_error(res: CliResult, *needles: str) -> None:
    assert res.code == 2, (res.out, res.err)
    assert 'Traceback' not in res.err and res.err.count('\n') == 1, res.err
    assert res.err.startswith('delay-control ')
    for needle in needles:
        assert needle in res.err, res.err


def test_bad_inputs_give_clear_errors(cli: Cli, tmp_path: Path) -> None:
    # a directory that is not a bag, a path that does not exist
    (tmp_path / 'empty').mkdir()
    _assert_clean_error(cli('report', tmp_path / 'empty'), 'is not a bag')
    _assert_clean_error(cli('replay', tmp_path / 'nope'), 'does not exist')
    _assert_clean_error(cli('bag', 'info', tmp_path / 'empty'), 'is not a bag')

    # a bag with states only: no reference, no commands, no configuration
    states = tmp_path / 'states_only'
    with BagWriter(states) as bag:
        bag.add_topic('joint_states', JS)
        for i in range(20):
            bag.write('joint_states', i * 10**6, joint_state(i * 10**6, ['a', 'b'], [0.1, 0.2], [0, 0], [0, 0]))
    _assert_clean_error(cli('report', states), "no reference topic 'reference'", 'joint_states', '--reference-topic')
    _assert_clean_error(cli('replay', states), 'reference')
    _assert_clean_error(cli('resim', states), 'stores no configuration')

    # an unknown message type where the states should be
    odd = tmp_path / 'odd_type'
    with BagWriter(odd) as bag:
        bag.add_topic('joint_states', 'my_msgs/msg/Sample', msgdef='float64 x\n', type_description_hash='')
        bag.add_topic('reference', FMA)
        bag.write('joint_states', 1, b'\x00\x01\x00\x00' + bytes(8))
        bag.write('reference', 1, multi_array([1.0]))
    _assert_clean_error(cli('report', odd), 'my_msgs/msg/Sample', 'sensor_msgs/msg/JointState')
    _assert_clean_error(cli('play', odd, '--topics', 'joint_states'), 'my_msgs/msg/Sample', 'not installed')
    _assert_clean_error(cli('play', odd, '--topics', 'nope'), 'nope', 'not in bag')

    # replay without a configuration and without an override
    run = recorded_run(tmp_path / 'run', run_config(duration=0.2))
    nocfg = tmp_path / 'nocfg'
    with BagWriter(nocfg) as bag:
        src = open_bag(run.path)
        for topic, info in src.topics.items():
            bag.add_topic(topic, info.msgtype)
        for topic, log_ns, _, msg in src.messages():
            bag.write(topic, log_ns, serialize(src.topics[topic].msgtype, msg, src.typestore))
    _assert_clean_error(cli('replay', nocfg), 'stores no configuration', '--controller')
    ok = cli('replay', nocfg, '--controller', 'pd')
    assert ok.code == 0 and 'pd' in ok.out

    # an empty bag (topics, no messages), a bag cut inside its magic
    empty = tmp_path / 'no_messages'
    with BagWriter(empty) as bag:
        bag.add_topic('joint_states', JS)
    _assert_clean_error(cli('report', empty), 'holds no messages')
    cut = tmp_path / 'cut_magic'
    cut.mkdir()
    (cut / 'cut_magic_0.mcap').write_bytes(b'\x89MC')
    _assert_clean_error(cli('report', cut), 'no joint states topic')
