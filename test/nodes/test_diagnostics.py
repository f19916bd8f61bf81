"""The nodes' /diagnostics: diagnostic_updater's naming, controller_manager's statistics keys."""

from __future__ import annotations

import math
import os
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from delay_control.diagnostic_names import node_of
from delay_control.nodes.pacing import Deferred, LoopStats
from delay_control.nodes.plant_sim import PlantSim
from delay_control.nodes.trajectory_generator import TrajectoryGenerator

CM_KEYS = {f'{s}.{k}' for s in ('periodicity', 'execution_time')
           for k in ('average', 'standard_deviation', 'min', 'max')}


def test_loop_stats_periodicity_in_hz_and_execution_time_in_us(monkeypatch) -> None:
    # ticks start at 0, 1 ms, 3 ms and last 200, 500, 100 us: two periods (1 ms, 2 ms)
    clock = iter([0, 0, 200_000, 1_000_000, 1_500_000, 3_000_000, 3_100_000, 4_000_000])
    monkeypatch.setattr(time, 'monotonic_ns', lambda: next(clock))
    stats = LoopStats()
    for _ in range(3):
        stats.tick()
        stats.steps()
        stats.done()
    out = stats.report()
    assert out['periodicity.average'] == pytest.approx(750.0)  # 1000 Hz and 500 Hz
    assert out['periodicity.standard_deviation'] == pytest.approx(250.0)
    assert (out['periodicity.min'], out['periodicity.max']) == (pytest.approx(500.0), pytest.approx(1000.0))
    assert out['execution_time.average'] == pytest.approx(800.0 / 3)
    assert (out['execution_time.min'], out['execution_time.max']) == (pytest.approx(100.0), pytest.approx(500.0))
    assert out['period_max_ms'] == pytest.approx(2.0) and out['loop_rate_hz'] == pytest.approx(750.0)


def test_loop_stats_give_the_vm_steal_of_each_window(monkeypatch, tmp_path) -> None:
    """From /proc/stat's first line (steal is its 8th number, in USER_HZ ticks), the difference per window."""
    stat = tmp_path / 'stat'

    def proc_stat(steal: int) -> None:
        stat.write_text(f'cpu  10 0 20 300 4 0 1 {steal} 0 0\ncpu0 5 0 10 150 2 0 1 0 0 0\n')

    hz = os.sysconf('SC_CLK_TCK')
    proc_stat(7)
    fd = os.open(stat, os.O_RDONLY)  # read again from its start at each report, as /proc/stat is
    monkeypatch.setattr('delay_control.realtime._proc_stat', lambda: (fd, 1000.0 / hz))
    stats = LoopStats()
    proc_stat(7 + 3 * hz // 100)  # 30 ms of steal in the first window
    assert stats.report()['steal_ms'] == pytest.approx(30.0)
    assert stats.report()['steal_ms'] == 0.0  # none since
    stat.write_text('')
    assert math.isnan(stats.report()['steal_ms'])  # unknown, never a number made up
    os.close(fd)


def test_loop_stats_without_ticks_gives_nan_and_done_without_tick_records_nothing() -> None:
    stats = LoopStats()
    stats.done()
    out = stats.report()
    assert CM_KEYS <= set(out) and all(math.isnan(out[k]) for k in CM_KEYS)


@pytest.mark.parametrize(('cls', 'node', 'task'), [(PlantSim, 'plant_sim', 'arm simulation'),
                                                  (TrajectoryGenerator, 'trajectory_generator', 'reference generator')])
def test_a_node_names_its_status_as_diagnostic_updater_does(ros, cls, node, task) -> None:
    diags: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 100)
    ros.node(cls, {'diagnostics_period': 0.2})
    ns = ros.namespace.lstrip('/')

    def mine() -> list:
        return [s for a in diags for s in a.status if s.name.startswith(f'{ns}/')]

    assert ros.spin_until(lambda: len(mine()) >= 3, 10.0)
    st = mine()[-1]
    # "<node fully qualified, no leading slash>: <task>", one hardware_id for the device
    assert st.name == f'{ns}/{node}: {task}'
    assert st.hardware_id == f'delay_control/{ns}/{node}'
    assert node_of(st.name) == f'{ns}/{node}'
    values = {kv.key: kv.value for kv in st.values}
    assert CM_KEYS | {'loop_rate_hz', 'period_p50_ms', 'period_p99_ms', 'period_max_ms'} <= set(values)
    v = {k: float(values[k]) for k in CM_KEYS | {'period_max_ms'}}
    # one window's periods in both forms: the slowest tick is the lowest rate
    assert v['periodicity.min'] == pytest.approx(1e3 / v['period_max_ms'], rel=1e-4)
    assert v['periodicity.min'] <= v['periodicity.average'] <= v['periodicity.max']
    assert 0.0 < v['execution_time.min'] <= v['execution_time.average'] <= v['execution_time.max']


def test_a_status_is_taken_in_the_loops_thread_and_computed_in_the_workers(ros) -> None:
    """The window's figures (sorts, text, serialization) are the worker's, not the executor's thread's.

    And the stop's status (``publish_now``, the run's last window) comes after every one taken before it.
    """
    diags: list[DiagnosticArray] = []
    ros.probe.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 100)
    plant = ros.node(PlantSim, {'diagnostics_period': 0.1})
    here = threading.get_ident()
    taken: list[int] = []
    computed: list[int] = []

    class Probe(Deferred):
        def figures(self) -> dict[str, int]:
            computed.append(threading.get_ident())
            return {'probe_window': len(computed)}

    build = plant.diag._build

    def probed() -> tuple:
        taken.append(threading.get_ident())
        level, message, values = build()
        return level, message, {**values, 'probe': Probe()}

    plant.diag._build = probed
    ns = ros.namespace.lstrip('/')
    assert ros.spin_until(lambda: len(computed) >= 3, 10.0)
    plant.diag.publish()
    plant.diag.publish_now()  # in this thread, after the one just taken
    assert set(taken) == {here} and computed[-1] == here and set(computed[:-1]) == {plant.worker._thread.ident}
    assert ros.spin_until(lambda: sum(s.name.startswith(f'{ns}/') for a in diags for s in a.status) >= len(computed))
    windows = [int(kv.value) for a in diags for s in a.status if s.name.startswith(f'{ns}/')
               for kv in s.values if kv.key == 'probe_window']
    assert windows == sorted(windows) and windows[-1] == len(computed)
    assert 'probe' not in {kv.key for a in diags for s in a.status for kv in s.values}  # expanded, not a repr
