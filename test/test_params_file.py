"""Parameter files as rcl reads them: the offline loader gives each node what rclpy gives it.

The independent fact is rclpy itself: each file is handed to a real rclpy node with
``--ros-args --params-file`` (and a namespace), which takes the values rcl's parser and
rclpy's node-name matching assign to it; ``load_params_file`` (a file) and ``config_values``
(a configuration stored in a bag) must agree, for every key form rcl accepts.  Files with unknown
nodes or parameters are refused in one line each.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest
import yaml

from delay_control import param_files, params
from delay_control.cli import main
from delay_control.core.errors import ConfigError

rclpy = pytest.importorskip('rclpy')
from rclpy.context import Context  # noqa: E402 -- after the importorskip
from rclpy.node import Node  # noqa: E402 -- after the importorskip
from rclpy.signals import SignalHandlerOptions  # noqa: E402 -- after the importorskip

FILES = {
    'wildcard namespace': '''
        /**/predictor_controller:
          ros__parameters:
            assumed_delay: 0.1
            pd_ctr: {kb: [10.0, 1.0]}
        ''',
    'fully qualified': '''
        /arm/predictor_controller:
          ros__parameters:
            assumed_delay: 0.12
        /arm/delay_relay:
          ros__parameters:
            delay: 0.12
        ''',
    'nested namespace maps, then /** (file order: the later value wins)': '''
        arm:
          predictor_controller:
            ros__parameters:
              rate_hz: 250.0
              controller: pid
        /**:
          ros__parameters:
            rate_hz: 500.0
        ''',
    'single-token wildcard': '''
        /*/*:
          ros__parameters:
            diagnostics_period: 2.0
        /arm/plant_sim:
          ros__parameters:
            fd: [1.0, 0.5]
        ''',
    'leading slash left out, /** first': '''
        /**:
          ros__parameters:
            rate_hz: 500.0
        arm/trajectory_generator:
          ros__parameters:
            rate_hz: 100.0
        ''',
    'a section written twice: rcl merges it into the first': '''
        /**:
          ros__parameters:
            diagnostics_period: 2.0
            realtime: {policy: fifo, priority: 10}
        /arm/predictor_controller:
          ros__parameters: {rate_hz: 250.0}
        /**:
          ros__parameters:
            rate_hz: 500.0
            realtime: {priority: 20}
        ''',
}
#: Parameters every rclpy node declares itself.
BUILTIN = ('use_sim_time', 'start_type_description_service')
NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator')


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / 'params.yaml'
    path.write_text(textwrap.dedent(text), encoding='utf-8')
    return path


def _rclpy_values(path: Path, node: str, namespace: str) -> dict:
    """The parameter overrides a real rclpy node named ``node`` in ``namespace`` takes from ``path``."""
    context = Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path)],
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        n = Node(node, namespace=namespace, context=context, automatically_declare_parameters_from_overrides=True)
        try:
            got = {p.name: p.value for p in n._parameters.values() if p.name not in BUILTIN}
        finally:
            n.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    return {k: list(v) if isinstance(v, (list, tuple)) or hasattr(v, 'tolist') else v for k, v in got.items()}


@pytest.mark.parametrize('name', list(FILES))
def test_each_node_gets_what_rclpy_gives_it(tmp_path: Path, name: str) -> None:
    path = _write(tmp_path, FILES[name])
    ours = params.load_params_file(path)  # namespace: that of the named sections (/arm), else the root
    assert any(ours.values()), 'the file must set something'
    for node in NODES:
        theirs = _rclpy_values(path, node, '/arm')
        assert ours[node] == theirs, (node, ours[node], theirs)
    # the same file, the nodes in the root namespace: only what rcl gives them there
    for node in NODES:
        assert params.load_params_file(path, namespace='')[node] == _rclpy_values(path, node, '/'), node


@pytest.mark.parametrize(
    ('text', 'needle'),
    [
        ('/**/predictor_controler:\n  ros__parameters: {rate_hz: 500.0}\n', "unknown node 'predictor_controler'"),
        ('/arm/gripper:\n  ros__parameters: {x: 1}\n', "unknown node 'gripper'"),
        ('/**:\n  ros__parameters: {rate_hzz: 500.0}\n', "/**: unknown parameter 'rate_hzz'"),
        ('/**/plant_sim:\n  ros__parameters: {asumed_delay: 0.1}\n', "plant_sim: unknown parameter 'asumed_delay'"),
        ('/a b/plant_sim:\n  ros__parameters: {}\n', 'is not a node name rcl accepts'),
        ('/a/plant_sim:\n  ros__parameters: {}\n/b/plant_sim:\n  ros__parameters: {}\n', 'several namespaces'),
        ('plant_sim: 3\n', 'has no ros__parameters'),
        ('plant_sim:\n  ros__parameters: {fd: [1.0, 2.0}\n', 'cannot read parameter file'),
        ('? [a, b]\n: 1\n', 'unhashable key'),
    ],
)
def test_unknown_keys_and_nodes_are_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       text: str, needle: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match='.'):
        params.load_params_file(path)
    assert main(['sim', '--config', str(path), '--duration', '0.01']) == 2
    err = capsys.readouterr().err
    assert needle in err and 'Traceback' not in err and len(err.strip().splitlines()) == 1, err


def test_every_tool_takes_such_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, '''
        /**/predictor_controller:
          ros__parameters:
            controller: pd
        /arm/delay_relay:
          ros__parameters:
            delay: 0.1
        ''')
    assert main(['sim', '--config', str(path), '--duration', '1', '--json']) == 0
    (row,) = json.loads(capsys.readouterr().out)['rows']
    assert row['controller'] == 'pd' and row['delay_ms'] == pytest.approx(100.0)


def test_a_stored_configuration_with_rcl_keys_reads_the_same() -> None:
    """A bag's configuration written by another tool keeps rcl's keys; the offline tools read it the same way."""
    rcl_style = {'/**': {'rate_hz': 500.0}, '/**/delay_relay': {'delay': 0.1},
                 '/predictor_controller': {'controller': 'pd', 'assumed_delay': 0.1}, 'run': {'flags': {'x': 1}}}
    plain = {'plant_sim': {'rate_hz': 500.0}, 'delay_relay': {'delay': 0.1, 'rate_hz': 500.0},
             'predictor_controller': {'controller': 'pd', 'assumed_delay': 0.1, 'rate_hz': 500.0},
             'trajectory_generator': {'rate_hz': 500.0}}
    assert params.experiment(rcl_style) == params.experiment(plain)
    assert params.experiment(rcl_style).rate_hz == 500.0 and params.experiment(rcl_style).delay == 0.1
    for node in NODES:
        assert params.config_values(rcl_style, node) == plain[node]


#: Configurations as a bag may store them: the recorder's ``{key: {param: value}}`` (nested maps are
#: parameter groups) or another tool's parameter-file layout.  Each is handed to rclpy as a file.
STORED = {
    '/** after a named node: the later value wins': {
        'predictor_controller': {'rate_hz': 250.0, 'controller': 'pid'},
        '/**': {'rate_hz': 500.0, 'diagnostics_period': 2.0},
    },
    'named node after /**: the later value wins': {
        '/**': {'rate_hz': 500.0, 'diagnostics_period': 2.0},
        '/predictor_controller': {'rate_hz': 250.0},
        'delay_relay': {'delay': 0.08},
    },
    'namespaced names, /**/name and /*/*': {
        '/arm/predictor_controller': {'assumed_delay': 0.12, 'pd_ctr': {'kb': [10.0, 1.0]}},
        '/**/delay_relay': {'delay': 0.12, 'jitter': 0.01},
        '/*/*': {'diagnostics_period': 3.0},
        '/**/predictor_controller': {'pd_ctr.kb': [20.0, 2.0]},
        '/arm/plant_sim': {'fd': [1.0, 0.5]},
        'run': {'flags': {'x': 1}},
    },
    'nested groups and dotted names are one parameter': {
        '/**': {'realtime': {'policy': 'fifo', 'priority': 10}},
        'plant_sim': {'realtime.priority': 20, 'sensing': {'seed': 3}},
    },
    'parameter-file layout, nested namespace maps': {
        'arm': {'predictor_controller': {'ros__parameters': {'rate_hz': 250.0, 'controller': 'pd'}}},
        '/**': {'ros__parameters': {'rate_hz': 500.0}},
        '/arm/trajectory_generator': {'ros__parameters': {'rate_hz': 100.0}},
    },
}


def _as_params_file(tmp_path: Path, config: dict) -> Path:
    doc = config if param_files.is_params_file(config) else {k: {'ros__parameters': v} for k, v in config.items()}
    path = tmp_path / 'stored.yaml'
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
    return path


@pytest.mark.parametrize('name', list(STORED))
def test_a_stored_configuration_gives_each_node_what_rclpy_gives_it(tmp_path: Path, name: str) -> None:
    """The one reader (bag side) against rclpy, in the namespace it picks and in the root."""
    config = STORED[name]
    path = _as_params_file(tmp_path, config)
    found = param_files.stored_sections(config)
    picked = param_files.namespace_of(found, params.NODE_PARAMS, name)
    for node in NODES:
        declared = set(params.defaults(node))
        # rclpy declares every override it is given; the node takes those it declares
        theirs = {k: v for k, v in _rclpy_values(path, node, '/' + picked).items() if k in declared}
        assert params.config_values(config, node) == theirs, (node, theirs)
        root = {k: v for k, v in _rclpy_values(path, node, '/').items() if k in declared}
        assert param_files.node_values(found, node, declared, '') == root, (node, root)
    assert any(params.config_values(config, n) for n in NODES), 'the configuration must set something'


def test_a_stored_configuration_in_file_layout_reads_as_the_recorders() -> None:
    plain = STORED['namespaced names, /**/name and /*/*']
    wrapped = {k: {'ros__parameters': v} for k, v in plain.items()}
    junk = {**wrapped, 'a b/plant_sim': {'ros__parameters': {'fd': [9.0, 9.0]}}, 'x': 3}
    for node in NODES:
        assert params.config_values(junk, node) == params.config_values(plain, node)
    assert params.config_values(plain, 'predictor_controller')['pd_ctr.kb'] == [20.0, 2.0]


def test_the_committed_path_trace_is_a_relay_trace() -> None:
    """config/traces/loopback_udp_1khz.yaml: a measured trace the relay takes as it is (doc/delay_relay.md)."""
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / 'config' / 'traces' / 'loopback_udp_1khz.yaml'
    relay = params.load_params_file(path)['delay_relay']
    assert relay['delay_model'] == 'trace' and params.check('delay_relay', relay) == []
    trace = relay['delay_trace']
    assert len(trace) == 5000 and min(trace) > 0 and max(trace) < 0.1  # one-way delays of a local path, s
    assert 'UDP over 127.0.0.1' in path.read_text(encoding='utf-8').splitlines()[0]
