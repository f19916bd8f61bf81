"""``run --plant external`` against the ros2_control test drive: a process per node, wall clock, 20 s.

The drive (delay_control.testing.drive) is another process, as ros2_control on a robot PC: its own joint
order with an extra joint whose effort is NaN, ros2_control's QoS, an arm 15 % heavier than the controller's
model.  The configuration is the default with torque_policy clamp (``clamp_config``, as the other wall
tests): a 2-core machine shared with other test runs can stall the loop long enough to reach a torque
limit, and the paper's abort would end the run; what this test checks is the path to a real drive, not
how well the loop holds on a loaded machine (idle here: RMS 0.44 / 0.85 deg; at load average 6 the loop went
unstable, clamped at the limits, and every assertion below still held).
"""

from __future__ import annotations

import numpy as np

from delay_control.bag import open_bag

from run_procs import Drive, clamp_config, orchestrate, worst_period_p99_ms  # noqa: F401 - fixtures

DURATION = 20.0


def test_a_20_s_run_against_the_drive_completes_and_the_drive_applies_our_commands(orchestrate, clamp_config,
                                                                                 tmp_path) -> None:
    drive = Drive(tmp_path)
    try:
        drive.wait_up()
        o = orchestrate('drive', '--config', str(clamp_config), '--plant', 'external', '--clock', 'wall',
                        '--duration', f'{DURATION:g}', '--processes', 'node')
        code = o.wait(timeout=240)
        text = o.text()
        assert code == 0, text + '\n--- drive ---\n' + drive.text()
        assert drive.proc.poll() is None  # the run leaves the drive alone
    finally:
        report = drive.stop()
    s = o.summary()
    assert s['status'] == 'completed' and s['plant'] == 'external' and s['single_process'] is False
    assert 'plant_sim' not in o.pids() and s['run_s'] >= DURATION
    # every topic our nodes publish is in the bag, message for message; the drive's own count is unknown
    assert s['lossless'] is True, s['messages']
    assert s['messages']['/joint_states']['published'] is None
    assert all(m['lost'] == 0 for t, m in s['messages'].items() if t != '/joint_states'), s['messages']

    bag = open_bag(o.out / 'bag')
    sent = bag.multi_array('/effort_controller/commands').data  # what the relay gave the drive, joint1/joint2
    js = bag.joint_states('/joint_states', ['joint1', 'joint2'])  # by name from the drive's order
    ours = {(float(a), float(b)) for a, b in sent}
    ref = bag.joint_trajectory('/reference', ['joint1', 'joint2']).stamp
    during = (js.stamp > ref.min() + 100_000_000) & (js.stamp <= ref.max())  # the run, after the first 0.1 s
    applied = [(float(a), float(b)) for a, b in js.effort[during]]
    # the drive applies our commands exactly (its own joint order mapped by name), or zero after a timeout
    foreign = [e for e in applied if e not in ours and e != (0.0, 0.0)]
    assert not foreign, foreign[:5]
    # ... commands that change from tick to tick, not one held (a loaded machine sends fewer: no rate is asserted)
    assert len({e for e in applied if e != (0.0, 0.0)}) > 1000, len(applied)
    # ... after the configured 50 ms and a few ms of transport and latching (fitted over the whole bag). The
    # fit times each command by the recorder's log time, which comes after its publication: as a normal
    # user, with the recorder at the default scheduler, the fit once came out at 49.89 ms
    # The upper bound grows with the run's own worst period p99: a loop that runs late adds its lateness
    # (a slow period of the VM gave the main job 70 ms with periods p99 14 ms)
    total = s['applied_delay']['measured']['total']['ms']
    late = worst_period_p99_ms(s)
    assert 49.0 <= total < 65.0 + late, (s['applied_delay'], late)
    assert np.all(np.isfinite(s['error_deg']['rms'])), s['error_deg']

    c = report['counters']
    assert report['arm']['p1'] > 3.473 * 1.1 and report['config']['state_order'] == ['joint2', 'gripper', 'joint1']
    assert 1000 < c['commands'] <= s['messages']['/effort_controller/commands']['published'], c
    assert c['dropped_non_finite'] == 0 and c['dropped_wrong_length'] == 0, c
