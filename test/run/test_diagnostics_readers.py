"""Readers map a /diagnostics status to its node: diagnostic_updater's naming and the old one."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from delay_control.bag import BagWriter, jazzy_typestore, open_bag, serialize
from delay_control.diagnostic_names import node_of
from delay_control.run.summary import diagnostics_by_node, relay_delay, timing

DIAG = 'diagnostic_msgs/msg/DiagnosticArray'
T = jazzy_typestore().types


@pytest.mark.parametrize(('name', 'node'), [
    ('plant_sim: arm simulation', 'plant_sim'),  # diagnostic_updater's '<node>: <task>'
    ('arm1/plant_sim: arm simulation', 'arm1/plant_sim'),  # in a namespace
    ('/plant_sim', 'plant_sim'),  # bags recorded before: the fully qualified node name
    ('/arm1/plant_sim', 'arm1/plant_sim'),
    ('delay_relay: a: b', 'delay_relay'),  # only the first ': ' separates the task
])
def test_node_of_reads_both_namings(name: str, node: str) -> None:
    assert node_of(name) == node


def _array(stamp: int, statuses: list[tuple[str, str, dict[str, str]]]) -> bytes:
    status = [T['diagnostic_msgs/msg/DiagnosticStatus'](
        level=0, name=name, message='ok', hardware_id=hw,
        values=[T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in values.items()])
        for name, hw, values in statuses]
    stamp_msg = T['builtin_interfaces/msg/Time'](sec=stamp // 10**9, nanosec=stamp % 10**9)
    return serialize(DIAG, T[DIAG](header=T['std_msgs/msg/Header'](stamp=stamp_msg, frame_id=''), status=status))


def test_old_and_new_named_statuses_group_by_node(tmp_path: Path) -> None:
    path = tmp_path / 'bag'
    t0 = 1_700_000_000 * 10**9
    with BagWriter(path) as bag:
        bag.add_topic('/diagnostics', DIAG)
        for i in range(4):
            # two windows named the old way (one hardware_id 'delay_control'), two the new way
            old = i < 2
            plant = '/plant_sim' if old else 'plant_sim: arm simulation'
            relay = '/delay_relay' if old else 'delay_relay: delay channel'
            bag.write('/diagnostics', t0 + i * 10**9, _array(t0 + i * 10**9, [
                (plant, 'delay_control' if old else 'delay_control/plant_sim',
                 {'loop_rate_hz': str(1000.0 - i), 'period_p50_ms': '1', 'period_p99_ms': str(1 + i),
                  'period_max_ms': str(2 + i), 'missed_deadlines': str(i)}),
                (relay, 'delay_control' if old else 'delay_control/delay_relay',
                 {'relayed': str(100 * (i + 1)), 'applied_delay_mean_ms': str(50.0 + i),
                  'applied_delay_p99_ms': str(51.0 + i), 'applied_delay_max_ms': str(52.0 + i)}),
            ]))
    diag = diagnostics_by_node(open_bag(path))
    assert set(diag) == {'plant_sim', 'delay_relay'}
    assert [r['loop_rate_hz'] for r in diag['plant_sim']] == ['1000.0', '999.0', '998.0', '997.0']
    t = timing(diag)['plant_sim']
    assert t['period_max_ms'] == 5.0 and t['missed_deadlines'] == 3.0  # the worst, the last: across both namings
    assert t['period_p99_ms'] == 4.0 and t['period_p99_steady_ms'] == 3.0  # the stop's window left out of steady
    assert math.isnan(t['execution_time_us'])  # not in these windows: no number made up
    assert relay_delay(diag) == {'mean_ms': pytest.approx(51.5), 'p99_ms': 54.0, 'max_ms': 55.0}
