"""Fast DDS shared memory: what a run's killed processes leave in /dev/shm goes at its end, nothing live is touched."""

from __future__ import annotations

import fcntl
import json
import os
import signal
import time

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray

from delay_control.ros_env import SHM_SEGMENT_BYTES, claim_domain, ros_environ
from delay_control.run import shm

from run_procs import clamp_config, orchestrate  # noqa: F401 - fixtures


def _live_holdings() -> set[str]:
    return shm.held_by(int(p) for p in os.listdir('/proc') if p.isdigit())


def test_a_killed_childs_shared_memory_is_removed_and_a_live_participants_kept(orchestrate, clamp_config) -> None:
    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)  # the session's domain
    node = Node('shm_probe', context=ctx)
    node.create_publisher(Float64MultiArray, '/shm_probe', 10)
    try:
        mine = shm.held_by([os.getpid()])
        assert any(n.endswith('_el') for n in mine), mine  # Fast DDS shared memory is in use here
        # the run on a domain of its own: it and the probe never talk, so the probe maps none of its ports
        env = ros_environ(claim_domain())
        o = orchestrate('shm', '--config', str(clamp_config), '--duration', '60', '--clock', 'lockstep',
                        '--single-process', env=env)
        o.wait_for('starting')
        pids = o.pids()
        theirs = shm.held_by(pids.values()) - mine
        assert any(n.startswith('fastrtps_port') for n in theirs) and any(n.endswith('_el') for n in theirs), theirs
        os.kill(pids['loop'], signal.SIGKILL)  # its files stay behind: no Fast DDS code runs
        assert o.wait(timeout=120) == 1, o.text()
        removed = o.summary()['shm_removed']
        # what is left of theirs is only what a live process holds (e.g. a port another run reuses)
        left = {n for n in theirs if (shm.SHM_DIR / n).exists()} - _live_holdings()
        assert not left, left
        assert removed > 0
        assert all((shm.SHM_DIR / n).exists() for n in mine), mine - {n for n in mine if (shm.SHM_DIR / n).exists()}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_only_a_dead_owners_files_go(tmp_path) -> None:
    """In a private directory: a held lock keeps its segment; a free one, or none, lets it go."""
    for base in ('fastrtps_00000000000000aa', 'fastrtps_00000000000000bb', 'fastrtps_port7777'):
        (tmp_path / base).write_bytes(b'x')
        (tmp_path / f'{base}_el').write_bytes(b'')
    (tmp_path / 'sem.fastrtps_port7777_mutex').write_bytes(b'')
    (tmp_path / 'unrelated').write_bytes(b'')
    with open(tmp_path / 'fastrtps_00000000000000aa_el', 'rb') as owner:
        fcntl.flock(owner, fcntl.LOCK_EX)  # a live owner
        removed = shm.remove_dead(['fastrtps_00000000000000aa', 'fastrtps_00000000000000bb_el',
                                   'fastrtps_port7777', 'unrelated'], tmp_path)
    assert sorted(removed) == ['fastrtps_00000000000000bb', 'fastrtps_00000000000000bb_el', 'fastrtps_port7777',
                               'fastrtps_port7777_el', 'sem.fastrtps_port7777_mutex']
    assert sorted(p.name for p in tmp_path.iterdir()) == ['fastrtps_00000000000000aa', 'fastrtps_00000000000000aa_el',
                                                          'unrelated']


def test_a_recorder_held_up_longer_than_fast_dds_defaults_allow_loses_nothing(orchestrate, clamp_config) -> None:
    """1.5 s without reading: past the writers' depth (1 s), Fast DDS's default port queue (0.13 s) and its
    port health timeout (1 s), inside the run profile's queue (2 s of the loop's four streams)."""
    o = orchestrate('held', '--config', str(clamp_config), '--duration', '6', '--clock', 'wall', '--no-figures')
    o.wait_for('starting')
    pids = o.pids()
    recorder = pids['recorder']
    spec = {t['name']: t for t in json.loads((o.out / 'recorder.json').read_text())['topics']}
    assert not spec['/joint_states']['reliable'] and spec['/predictor_controller/step_info']['reliable']
    time.sleep(1.0)
    # the run profile was read (Fast DDS falls back to its defaults on a profile it cannot parse): the
    # segments the loop writes the recorder's messages into have the profile's size
    shared = shm.held_by([recorder]) & shm.held_by([pids['loop']])
    sizes = [(shm.SHM_DIR / n).stat().st_size for n in shared
             if not n.endswith('_el') and not n.startswith(('fastrtps_port', 'sem.'))]
    assert sizes and min(sizes) >= SHM_SEGMENT_BYTES, sizes
    os.kill(recorder, signal.SIGSTOP)
    try:
        time.sleep(1.5)
    finally:
        os.kill(recorder, signal.SIGCONT)
    code, text = o.finish()
    s = o.summary()
    assert code == 0, text
    assert s['stall']['ms'] >= 1400, s['stall']  # the bag shows the hold ...
    lost = {t: (m['published'], m['recorded']) for t, m in s['messages'].items() if m['published'] != m['recorded']}
    assert s['lossless'] and not lost, lost  # ... and nothing of it is lost
