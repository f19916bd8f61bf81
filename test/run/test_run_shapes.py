"""Process shapes (``run --processes``): every shape runs the same loop, and a composed process that
fails still names the node whose code failed."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np
import pytest

from delay_control import params
from delay_control.core.simulate import simulate
from delay_control.failures import culprit, line, node_in

from run_procs import clamp_config, orchestrate  # noqa: F401 - fixtures

#: Injected into the composed process only (found by its command line): the controller's law
#: raises after 300 steps, as a bug in one node's code would.
FAULT = textwrap.dedent('''
    from pathlib import Path
    if b'delay_control.nodes.compose' in Path('/proc/self/cmdline').read_bytes():
        from delay_control.nodes.predictor_controller import PredictorController
        _compute, _calls = PredictorController._compute, [0]

        def _failing(self, state, ref):
            _calls[0] += 1
            if _calls[0] > 300:
                raise RuntimeError('injected fault in the law')
            return _compute(self, state, ref)

        PredictorController._compute = _failing
''')


@pytest.mark.parametrize('shape', ['one', 'control', 'node'])
def test_every_shape_runs_the_same_lockstep_loop(orchestrate, shape: str) -> None:
    o = orchestrate(shape, '--clock', 'lockstep', '--duration', '0.5', '--processes', shape, '--no-figures')
    code, text = o.finish()
    assert code == 0, text
    s = o.summary()
    groups = {'one': {'loop'}, 'control': {'plant_sim', 'control'},
              'node': {'plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator'}}[shape]
    assert set(o.pids()) == groups | {'recorder'}
    assert set(s['process_groups']) == groups and s['processes'] == shape
    # lockstep is deterministic: the offline simulator's numbers, whatever the shape
    res = simulate(params.experiment(params.load_params_file(o.out / 'params.yaml')))[0]
    np.testing.assert_allclose(s['error_deg']['rms'], res.rms_deg, rtol=1e-9)
    assert s['lossless'] is True


def test_a_failing_node_in_a_composed_process_is_named(orchestrate, clamp_config, tmp_path: Path) -> None:
    inject = tmp_path / 'inject'
    inject.mkdir()
    (inject / 'sitecustomize.py').write_text(FAULT, encoding='utf-8')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(inject), os.environ.get('PYTHONPATH')])))
    o = orchestrate('fault', '--config', str(clamp_config), '--duration', '20', '--processes', 'one',
                    '--realtime', 'off', '--no-figures', env=env)
    code, text = o.finish()
    assert code == 1, text
    s = o.summary()
    assert s['failed_node'] == 'predictor_controller', text
    assert 'process loop' in s['reason'] and 'exited with status 1' in s['reason'], s['reason']
    log = (o.out / 'logs' / 'loop.log').read_text(encoding='utf-8')
    assert 'node predictor_controller failed: RuntimeError: injected fault in the law' in log
    assert 'stopping: commanded zero torque' in log  # the controller's last word, as the process ended


class _Node:
    def __init__(self, name: str) -> None:
        self.name = name

    def callback(self, other: _Node | None = None) -> None:
        if other is not None:
            other.callback()
        raise ValueError(self.name)


def test_the_culprit_is_the_innermost_node_on_the_traceback() -> None:
    a, b = _Node('a'), _Node('b')
    try:
        a.callback(b)
    except ValueError as err:
        assert culprit(err.__traceback__, [a, b]) is b
        assert culprit(err.__traceback__, [a]) is a
        assert culprit(err.__traceback__, []) is None
        text = f'[FATAL] [1.0] [delay_control]: {line("plant_sim", err)}\n  Traceback ...'
    assert node_in(text) == 'plant_sim' and node_in('no such line') is None
