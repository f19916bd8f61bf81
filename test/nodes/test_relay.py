"""delay_relay alone, fed by the test."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from delay_control.core.errors import ConfigError
from delay_control.nodes.qos import QOS_LOCKSTEP
from delay_control.nodes.delay_relay import DelayRelay
from delay_control.nodes.pacing import expand


def _wire(ros, qos=1000, msg_type=Float64MultiArray):
    out = []
    ros.probe.create_subscription(msg_type, 'output', lambda m: out.append((time.monotonic(), m)), qos)
    pub = ros.probe.create_publisher(msg_type, 'input', qos)
    return pub, out


def _connected(ros, relay, pub):
    return ros.spin_until(lambda: pub.get_subscription_count() >= 1
                          and relay.count_subscribers(relay._pub.topic_name) >= 1, 5.0)


def test_wall_shift_by_delay_in_order_none_lost(ros) -> None:
    delay = 0.03
    pub, out = _wire(ros)
    relay = ros.node(DelayRelay, {'delay': delay})
    assert _connected(ros, relay, pub)
    sent = []

    def tick() -> None:
        if len(sent) < 300:
            sent.append(time.monotonic())
            pub.publish(Float64MultiArray(data=[float(len(sent) - 1)]))

    timer = ros.probe.create_timer(0.001, tick)
    assert ros.spin_until(lambda: len(out) >= 300, 10.0)
    ros.probe.destroy_timer(timer)
    assert [m.data[0] for _, m in out] == [float(i) for i in range(300)]
    err = np.array([t - sent[int(m.data[0])] - delay for t, m in out])
    assert err.min() > -2e-4  # never early (the relay stamps on arrival)
    # within one 1 kHz tick, plus how late this test's own executor ran (its timer's p99 beyond the period:
    # a slow CI machine gave a median of 1.39 ms); the tail is loose, as the machine may be busy (2 cores)
    late = max(0.0, float(np.percentile(np.diff(sent), 99)) - 1e-3)
    assert np.median(err) < 1e-3 + late, (np.median(err), late)
    assert err.max() < 0.2
    level, _, taken = relay._status()
    values = expand(taken)  # as published: the window's figures computed
    assert values['relayed'] == 300 and values['dropped'] == 0 and values['overflow'] == 0
    assert 0 <= values['delay_error_mean_ms'] < 5.0
    assert values['delay_error_p99_ms'] >= values['delay_error_mean_ms']


def test_any_message_type_relayed_serialized(ros) -> None:
    pub, out = _wire(ros, msg_type=JointState)
    relay = ros.node(DelayRelay, {'delay': 0.0, 'message_type': 'sensor_msgs/msg/JointState'})
    assert _connected(ros, relay, pub)
    msg = JointState(name=['a', 'b'], position=[1.5, -2.5], velocity=[0.25, 0.0], effort=[float('nan'), 3.0])
    msg.header.frame_id = 'base'
    pub.publish(msg)
    assert ros.spin_until(lambda: len(out) == 1, 5.0)
    got = out[0][1]
    assert list(got.name) == ['a', 'b'] and list(got.position) == [1.5, -2.5] and got.header.frame_id == 'base'
    assert np.isnan(got.effort[0]) and got.effort[1] == 3.0


def test_unknown_message_type_refused_at_start(ros) -> None:
    threads = set(threading.enumerate())
    with pytest.raises(ConfigError, match='message_type'):
        DelayRelay(context=ros.context, namespace=ros.namespace,
                   parameter_overrides=[Parameter('message_type', value='no_such_pkg/msg/Nope')])
    # and leaves no thread behind: a worker holding the node kept its participant alive, in the test
    # process and its ROS domain, where later runs' nodes then did not answer (CI, 2026-12-21)
    assert set(threading.enumerate()) == threads


def _lockstep_run(ros, params, n):
    pub, out = _wire(ros, qos=QOS_LOCKSTEP)
    relay = ros.node(DelayRelay, {'lockstep': True, **params})
    assert _connected(ros, relay, pub)
    ros.spin_for(0.05)
    for i in range(n):
        pub.publish(Float64MultiArray(data=[float(i)]))
        assert ros.spin_until(lambda i=i: len(out) == i + 1, 5.0)  # exactly one output per input
    ros.spin_for(0.02)
    assert len(out) == n
    return relay, [list(m.data) for _, m in out]


def test_lockstep_exact_sample_shift(ros) -> None:
    relay, out = _lockstep_run(ros, {'delay': 0.005}, 20)
    assert out == [[]] * 5 + [[float(i)] for i in range(15)]
    assert relay.counters['relayed'] == 15


def test_lockstep_drops_are_seeded_and_repeat_the_previous_output(ros) -> None:
    p, seed, d, n = 0.3, 7, 3, 40
    _, out = _lockstep_run(ros, {'delay': 0.003, 'drop_probability': p, 'seed': seed}, n)
    rng = np.random.default_rng(seed)
    dropped = [rng.random() < p for _ in range(n)]  # constant model: one draw per message
    want, last = [], []
    for j in range(n):
        i = j - d
        if i >= 0 and not dropped[i]:
            last = [float(i)]
        want.append(last)
    assert out == want
    assert any(dropped[: n - d])


def test_runtime_delay_change_and_refusals(ros) -> None:
    relay = ros.node(DelayRelay, {'delay': 0.05, 'max_rate_hz': 100.0})
    assert relay.capacity == int(np.ceil(0.05 * 100 * 1.5)) + 100
    res = relay.set_parameters([Parameter('delay', value=-0.1)])[0]
    assert not res.successful and 'delay' in res.reason
    assert relay.get_parameter('delay').value == 0.05
    res = relay.set_parameters([Parameter('delay_model', value='weibull')])[0]
    assert not res.successful and 'delay_model' in res.reason
    res = relay.set_parameters([Parameter('delay_trace', value=[0.01, -0.02])])[0]
    assert not res.successful and 'delay_trace' in res.reason
    res = relay.set_parameters([Parameter('lockstep', value=True)])[0]
    assert not res.successful and 'lockstep' in res.reason
    assert relay.set_parameters([Parameter('delay', value=2.0)])[0].successful
    assert relay.params['delay'] == 2.0 and relay.capacity == 400


def test_overflow_refuses_newest(ros) -> None:
    pub, out = _wire(ros)
    relay = ros.node(DelayRelay, {'delay': 1.0, 'max_rate_hz': 10.0})  # room for 115
    assert _connected(ros, relay, pub)
    for i in range(130):
        pub.publish(Float64MultiArray(data=[float(i)]))
        assert ros.spin_until(lambda: relay.counters['received'] == i + 1, 2.0)
    assert relay.counters['overflow'] == 15 and relay.buffered == 115
    assert ros.spin_until(lambda: len(out) == 115, 5.0)
    assert [m.data[0] for _, m in out] == [float(i) for i in range(115)]


def test_lockstep_steps_model_shifts_by_each_message_s_delay(ros) -> None:
    """delay 3 samples, then 6 from t = 10 ms (input 10): nothing is reordered, the gap repeats the last output."""
    relay, out = _lockstep_run(ros, {'delay': 0.003, 'delay_model': 'steps', 'delay_schedule': [0.010, 0.006]}, 24)
    want, last = [], []
    due = {}
    prev = -1
    for i in range(24):  # the relay's rule, written out: input i due at i + d_i, never before the one before
        prev = max(i + (3 if i < 10 else 6), prev)
        due.setdefault(prev, []).append(i)
    for j in range(24):
        if j in due:
            last = [float(due[j][-1])]
        want.append(last)
    assert out == want
    assert out[12] == [9.0] and out[15] == [9.0] and out[16] == [10.0]  # 3 samples, then the step's gap, then 6
    assert relay.capacity == int(np.ceil(0.006 * relay.params['max_rate_hz'] * 1.5)) + 100


def test_a_bad_delay_schedule_is_refused_naming_it(ros) -> None:
    relay = ros.node(DelayRelay, {'delay': 0.05})
    for bad in ([1.0], [2.0, 0.1, 1.0, 0.2]):  # odd; times not increasing
        res = relay.set_parameters([Parameter('delay_schedule', value=bad)])[0]
        assert not res.successful and 'delay_schedule' in res.reason
    assert relay.set_parameters([Parameter('delay_model', value='drift'),
                                 Parameter('delay_schedule', value=[1.0, 0.1])])[0].successful
    assert relay.capacity == int(np.ceil(0.1 * relay.params['max_rate_hz'] * 1.5)) + 100
