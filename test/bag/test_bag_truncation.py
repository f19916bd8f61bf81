"""Bags cut short (SIGKILL, full disk) read back up to the last intact chunk and can be repaired."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from bag_testdata import FMA, JS, T0, joint_state, multi_array, ser
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

import delay_control
from delay_control.bag import BagWriter, bag_info, format_info, open_bag, recover_bag

REPO = Path(__file__).resolve().parents[2]
assert Path(delay_control.__file__).resolve().parents[1] == REPO  # the checkout under test


def _bag(path: Path, n: int = 600) -> None:
    with BagWriter(path, chunk_size=3000, config={'run': 'cut'}) as bag:
        bag.add_topic('/js', JS)
        bag.add_topic('/cmd', FMA)
        for i in range(n):
            bag.write('/js', T0 + i * 10**6, ser(JS, joint_state(T0 + i * 10**6, ['a', 'b'], [i, -i])))
            bag.write('/cmd', T0 + i * 10**6 + 1, ser(FMA, multi_array([float(i)])))


def _chunks(mcap: Path) -> list[tuple[int, int, int]]:
    # (chunk end offset, first log time, last log time) of each chunk, from the intact file's index.
    with mcap.open('rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        out = []
        for ci in summary.chunk_indexes:
            out.append((ci.chunk_start_offset + ci.chunk_length, ci.message_start_time, ci.message_end_time))
    return sorted(out)


@pytest.fixture(scope='module')
def intact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('cut') / 'whole'
    _bag(path)
    return path


def _cut(intact: Path, dest: Path, size: int) -> Path:
    shutil.copytree(intact, dest)
    (dest / 'metadata.yaml').unlink()
    mcap = dest / 'whole_0.mcap'
    with mcap.open('r+b') as f:
        f.truncate(size)
    return dest


def test_cuts_at_many_offsets(intact: Path, tmp_path: Path) -> None:
    mcap = intact / 'whole_0.mcap'
    size = mcap.stat().st_size
    chunks = _chunks(mcap)
    full = open_bag(intact)
    js_all, cmd_all = full.joint_states('/js'), full.multi_array('/cmd')
    ends = [end for end, _, _ in chunks]
    cuts = sorted({
        0, 5, 8, 20, ends[0] - 1, ends[0], ends[0] + 5, ends[3] + 40, (ends[5] + ends[6]) // 2,
        ends[-1] - 1, ends[-1] + 3, size - 30, size - 1,
    })
    for k, cut in enumerate(cuts):
        bag = open_bag(_cut(intact, tmp_path / f'c{k}', cut))
        assert bag.truncated, cut
        complete = [(s, e) for end, s, e in chunks if end <= cut]
        last = max((e for _, e in complete), default=None)
        report = bag.reports[0]
        assert report.file_size == cut and report.bytes_valid <= cut and report.reason
        assert report.last_log_time_ns == last
        if last is None:
            assert bag.message_count == 0
            continue
        js = bag.joint_states('/js')
        expected = js_all.log_time <= last
        np.testing.assert_array_equal(js.log_time, js_all.log_time[expected])
        np.testing.assert_array_equal(js.position, js_all.position[expected])
        cmd = bag.multi_array('/cmd')
        np.testing.assert_array_equal(cmd.data, cmd_all.data[cmd_all.log_time <= last])
        assert report.messages == bag.message_count == len(js) + len(cmd)
        assert bag.config == {'run': 'cut'}  # the config record is written first, so it survives
        assert 'TRUNCATED' in format_info(bag_info(bag))


def test_damaged_tail_is_not_read(intact: Path, tmp_path: Path) -> None:
    ends = [end for end, _, _ in _chunks(intact / 'whole_0.mcap')]
    dest = _cut(intact, tmp_path / 'garbage', ends[2] + 200)
    with (dest / 'whole_0.mcap').open('r+b') as f:
        f.seek(ends[2] + 100)
        f.write(b'\x00' * 100)  # zeros where the next chunk was (e.g. lost page cache)
    bag = open_bag(dest)
    assert bag.truncated and bag.reports[0].last_log_time_ns is not None
    assert bag.reports[0].bytes_valid <= ends[2] + 100


CHILD = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, sys.argv[2])
    from delay_control.bag import BagWriter, serialize, jazzy_typestore
    T = jazzy_typestore().types
    bag = BagWriter(sys.argv[1], flush_interval=1.0, config={'child': True})
    bag.add_topic('/seq', 'std_msgs/msg/Float64MultiArray')
    layout = T['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    print('started', flush=True)
    i = 0
    while True:
        msg = T['std_msgs/msg/Float64MultiArray'](layout=layout, data=__import__('numpy').array([float(i)]))
        bag.write('/seq', time.time_ns(), serialize('std_msgs/msg/Float64MultiArray', msg))
        i += 1
        time.sleep(0.001)
    """
)


def test_sigkill_then_read_and_recover(tmp_path: Path) -> None:
    path = tmp_path / 'killed'
    proc = subprocess.Popen(
        [sys.executable, '-c', CHILD, str(path), str(REPO)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, 'PYTHONDONTWRITEBYTECODE': '1'},
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == 'started', proc.stderr.read() if proc.stderr else ''
        time.sleep(2.5)
        killed_at = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        if proc.stdout:
            proc.stdout.close()
        if proc.stderr:
            proc.stderr.close()
    assert proc.returncode is not None  # the child is dead

    assert not (path / 'metadata.yaml').exists()
    bag = open_bag(path)
    assert bag.truncated and bag.config == {'child': True}
    seq = bag.multi_array('/seq')
    values = seq.data[:, 0]
    assert len(values) > 200
    np.testing.assert_array_equal(values, np.arange(len(values)))  # a gap-free prefix
    # At most the last flush interval (1 s) is lost; allow scheduling slack on a busy machine.
    assert killed_at - int(seq.log_time[-1]) < 1.6e9

    report = recover_bag(path)
    assert report.rewritten and report.messages == len(values)
    assert (path / 'killed_0.mcap.orig').exists() and (path / 'metadata.yaml').exists()
    assert 'rewritten' in str(report)

    with (path / 'killed_0.mcap').open('rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(values)
        assert sum(1 for _ in reader.iter_messages()) == len(values)
        assert {m.name for m in reader.iter_metadata()} >= {'delay_control', 'rosbag2', 'delay_control.recovery'}
    with AnyReader([path]) as reader:
        logs = [log for _, log, _ in reader.messages()]
    np.testing.assert_array_equal(logs, seq.log_time)

    repaired = open_bag(path)
    assert not repaired.truncated and repaired.recovery is not None
    np.testing.assert_array_equal(repaired.multi_array('/seq').data, seq.data)
    info = bag_info(repaired)
    assert info['recovered']['messages'] == str(len(values)) and info['topics'][0]['count'] == len(values)
    assert recover_bag(path).rewritten is False  # complete now: left alone


def test_recover_keeps_metadata(intact: Path, tmp_path: Path) -> None:
    ends = [end for end, _, _ in _chunks(intact / 'whole_0.mcap')]
    dest = _cut(intact, tmp_path / 'rec', ends[4] + 10)
    before = open_bag(dest)
    js_before, raw_js, raw_cmd = before.joint_states('/js'), before.raw('/js'), before.raw('/cmd')
    report = recover_bag(dest, keep_original=False)
    assert not (dest / 'whole_0.mcap.orig').exists()
    after = open_bag(dest)
    assert not after.truncated and after.message_count == before.message_count == report.messages
    assert after.config == {'run': 'cut'}
    assert after.topics['/js'].qos == before.topics['/js'].qos
    assert after.topics['/js'].type_hash == before.topics['/js'].type_hash
    np.testing.assert_array_equal(after.joint_states('/js').position, js_before.position)
    meta = after.metadata_yaml
    assert meta is not None and meta['message_count'] == after.message_count
    assert {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']} == {
        '/js': len(raw_js), '/cmd': len(raw_cmd),
    }
