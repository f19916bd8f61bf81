"""Every node declares exactly the schema's parameters, with their descriptors."""

from __future__ import annotations

import math

import pytest
from rcl_interfaces.msg import ParameterType

from delay_control import params as schema
from delay_control.core.errors import ConfigError
from delay_control.nodes.delay_relay import DelayRelay
from delay_control.nodes.plant_sim import PlantSim
from delay_control.nodes.predictor_controller import PredictorController
from delay_control.nodes.trajectory_generator import TrajectoryGenerator

NODES = {'plant_sim': PlantSim, 'delay_relay': DelayRelay, 'predictor_controller': PredictorController,
         'trajectory_generator': TrajectoryGenerator}
TYPES = {'bool': ParameterType.PARAMETER_BOOL, 'int': ParameterType.PARAMETER_INTEGER,
         'float': ParameterType.PARAMETER_DOUBLE, 'str': ParameterType.PARAMETER_STRING,
         'float[]': ParameterType.PARAMETER_DOUBLE_ARRAY, 'str[]': ParameterType.PARAMETER_STRING_ARRAY}


@pytest.mark.parametrize('kind', list(NODES))
def test_declared_parameters_are_the_schema(ros, kind) -> None:
    node = ros.node(NODES[kind], any_source=False)  # the declared defaults, as a node started by hand has them
    declared = set(node._parameters) - {'use_sim_time', 'start_type_description_service'}  # rclpy's own
    table = {p.name: p for p in schema.NODE_PARAMS[kind]}
    assert declared == set(table)
    for name, p in table.items():
        d = node.describe_parameter(name)
        assert d.description == p.description and d.read_only == p.read_only and d.type == TYPES[p.kind], name
        value = node.get_parameter(name).value
        assert (value if isinstance(value, (str, bool, int, float)) else list(value)) == p.default, name
        if p.kind == 'float' and math.isfinite(p.lo) and math.isfinite(p.hi):
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == (p.lo, p.hi), name
        if p.kind == 'int':
            r = d.integer_range[0]
            assert (r.from_value, r.to_value) == (p.lo, p.hi), name
        if p.choices:
            assert all(c in d.additional_constraints for c in p.choices), name
        if p.length is not None:
            assert str(p.length) in d.additional_constraints, name
        if p.pattern is not None:
            assert p.pattern_help in d.additional_constraints, name


def test_bad_start_values_are_refused_naming_them(ros) -> None:
    from delay_control.nodes.parameters import overrides

    with pytest.raises(ConfigError, match='torque_limit'):
        PlantSim(context=ros.context, namespace=ros.namespace,
                 parameter_overrides=overrides({'torque_limit': [240.0, -1.0]}))
    with pytest.raises(ConfigError, match='p1'):
        PlantSim(context=ros.context, namespace=ros.namespace,
                 parameter_overrides=overrides({'p1': 0.1}))  # inertia not positive definite
    with pytest.raises(ConfigError, match='rate_hz'):
        TrajectoryGenerator(context=ros.context, namespace=ros.namespace,
                            parameter_overrides=overrides({'rate_hz': 0.5}))


_DEFAULTS = '''
import json, sys
sys.path.insert(0, sys.argv[1])
from delay_control import params
print(json.dumps({n: {k: v for k, v in params.defaults(n).items() if k.startswith('realtime.')}
                  for n in params.REALTIME_PRIORITY}))
'''


def _realtime_defaults(env_value: str | None) -> dict:
    """The nodes' realtime.* defaults in a fresh process whose DELAY_CONTROL_REALTIME is ``env_value``."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k != schema.REALTIME_ENV}
    if env_value is not None:
        env[schema.REALTIME_ENV] = env_value
    out = subprocess.run([sys.executable, '-c', _DEFAULTS, str(Path(__file__).resolve().parents[2])], env=env,
                         capture_output=True, text=True, timeout=60, check=True)
    return json.loads(out.stdout)


def test_a_node_started_by_hand_defaults_to_real_time_by_role_as_run_on_gives_it() -> None:
    from delay_control.run.plan import make_plan

    got = _realtime_defaults(None)
    want = {'plant_sim': 50, 'delay_relay': 50, 'predictor_controller': 50, 'trajectory_generator': 45}
    assert got == {n: {'realtime.policy': 'fifo', 'realtime.priority': p, 'realtime.cpus': '',
                       'realtime.lock_memory': True, 'realtime.gc': 'freeze', 'realtime.cpu_latency': 0}
                   for n, p in want.items()}
    plan = make_plan(realtime='on')  # the orchestrator's --realtime on gives every node exactly that
    assert {n: {k: v for k, v in plan.config[n].items() if k.startswith('realtime.')} for n in want} == got


def test_delay_control_realtime_off_makes_the_defaults_the_default_scheduler() -> None:
    got = _realtime_defaults('off')
    assert {v['realtime.policy'] for v in got.values()} == {'other'}
    assert not any(v['realtime.lock_memory'] for v in got.values())
    assert {v['realtime.gc'] for v in got.values()} == {'default'}
    assert {v['realtime.cpu_latency'] for v in got.values()} == {-1}
    # ... and so in this test process (the suite sets it), for the nodes the tests make
    assert schema.param('plant_sim', 'realtime.policy').default == 'other'
