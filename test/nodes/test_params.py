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
    node = ros.node(NODES[kind])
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
