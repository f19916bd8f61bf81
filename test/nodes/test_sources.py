"""The watch over who publishes what a node takes: a foreign publisher is named, counted and kept out."""

from __future__ import annotations

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from delay_control.core.errors import ConfigError
from delay_control.nodes.plant_sim import PlantSim
from delay_control.nodes.predictor_controller import PredictorController
from delay_control.nodes.stamps import stamp_ns
from delay_control.sources import endpoint


def _sender(ros, name: str, topic: str, msg, qos=10, period: float = 0.001) -> tuple[Node, list[int]]:
    """A node called ``name`` publishing ``msg()`` on ``topic`` every ``period``; the list counts its messages."""
    node = ros.add(Node(name, namespace=ros.namespace, context=ros.context))
    pub = node.create_publisher(type(msg()), topic, qos)
    sent = [0]

    def tick() -> None:
        pub.publish(msg())
        sent[0] += 1

    node.create_timer(period, tick)
    return node, sent


def _at(plant, k: int) -> int:
    """The stamp of the plant's sample ``k``, ns."""
    return plant.pacer.time_ns(k)


def _gid(ros, topic: str, node: str) -> str:
    infos = ros.probe.get_publishers_info_by_topic(f'{ros.namespace}/{topic}')
    return next(str(endpoint(i.node_name, i.node_namespace, i.endpoint_gid)) for i in infos if i.node_name == node)


def _statuses(ros, task: str) -> list[DiagnosticStatus]:
    got: list[DiagnosticStatus] = []
    name = f'{ros.namespace.lstrip("/")}/{task}'
    ros.probe.create_subscription(DiagnosticArray, '/diagnostics',
                                  lambda a: got.extend(s for s in a.status if s.name == name), 100)
    return got


def test_plant_refuses_a_foreign_command_publisher_and_holds_zero_torque(ros) -> None:
    states: list[JointState] = []
    ros.probe.create_subscription(JointState, 'joint_states', states.append, 1000)
    diags = _statuses(ros, 'plant_sim: arm simulation')
    plant = ros.node(PlantSim, {'diagnostics_period': 0.1}, any_source=False)
    assert plant.params['command_source'] == 'delay_relay'
    _sender(ros, 'delay_relay', 'effort_controller/commands', lambda: Float64MultiArray(data=[5.0, 0.0]))
    assert ros.spin_until(lambda: states and list(states[-1].effort) == [5.0, 0.0], 5.0)
    assert plant.sources.blocked is None and plant.counters['commands'] > 0
    # a foreign node, best effort as the rogue, at 1 kHz: [30, 5] would drive the arm hard
    _, sent = _sender(ros, 'rogue', 'effort_controller/commands', lambda: Float64MultiArray(data=[30.0, 5.0]),
                      qos=qos_profile_sensor_data)
    assert ros.spin_until(lambda: plant.sources.blocked is not None, 5.0)
    k = plant.k  # the block came at or before this sample
    assert ros.spin_until(lambda: len(states) > 50 and stamp_ns(states[-1].header.stamp) > _at(plant, k + 50)
                          and sent[0] > 50, 5.0)
    # never applied: zero torque from the period after the block on (a stall too), whoever sends what
    assert all(list(m.effort) != [30.0, 5.0] for m in states)
    after = [m for m in states if stamp_ns(m.header.stamp) >= _at(plant, k + 1)]
    assert len(after) > 40 and all(list(m.effort) == [0.0, 0.0] for m in after)
    rogue = _gid(ros, 'effort_controller/commands', 'rogue')
    assert rogue in plant.sources.blocked and f'expected {ros.namespace}/delay_relay' in plant.sources.blocked
    watch = plant.sources.watches['command_source']
    assert watch.refused > 0 and watch.values()['command_source.foreign'] == rogue
    # diagnostics: an ERROR that names the intruder (a run stops on it) and counts what was refused (the
    # first comes at the block itself, before any refusal: wait for a periodic one; a normal user's run once
    # took the first alone)
    def refused(s: DiagnosticStatus) -> int:
        return int({kv.key: kv.value for kv in s.values}.get('command_source.refused', 0))

    assert ros.spin_until(lambda: any(s.level == DiagnosticStatus.ERROR and rogue in s.message for s in diags), 5.0)
    ros.spin_until(lambda: any(s.level == DiagnosticStatus.ERROR and refused(s) > 0 for s in diags), 5.0)
    last = next(s for s in reversed(diags) if s.level == DiagnosticStatus.ERROR)
    values = {kv.key: kv.value for kv in last.values}
    assert last.message.startswith('aborted: foreign publisher on') and int(values['command_source.refused']) > 0
    # the stop reply's counters carry the same
    assert plant.gate._counters()['command_source.foreign'] == rogue
    # an empty source accepts any publisher (as ros2_control): the block lifts, commands apply again
    assert plant.set_parameters([Parameter('command_source', value='')])[0].successful
    assert plant.sources.blocked is None
    assert ros.spin_until(lambda: list(states[-1].effort) in ([5.0, 0.0], [30.0, 5.0]), 5.0)


def test_a_second_publisher_of_the_source_s_name_is_foreign(ros) -> None:
    plant = ros.node(PlantSim, {}, any_source=False)
    _sender(ros, 'delay_relay', 'effort_controller/commands', lambda: Float64MultiArray(data=[1.0, 0.0]),
                       period=0.01)
    assert ros.spin_until(lambda: plant.counters['commands'] > 3, 5.0)
    assert plant.sources.blocked is None
    impostor = ros.add(Node('delay_relay', namespace=ros.namespace, context=ros.context))
    pub = impostor.create_publisher(Float64MultiArray, 'effort_controller/commands', 10)
    assert ros.spin_until(lambda: plant.sources.blocked is not None, 5.0)
    infos = ros.probe.get_publishers_info_by_topic(f'{ros.namespace}/effort_controller/commands')
    both = {str(endpoint(i.node_name, i.node_namespace, i.endpoint_gid)) for i in infos}
    watch = plant.sources.watches['command_source']
    accepted, foreign = str(watch._check.accepted), watch.values()['command_source.foreign']
    # the one that published first stays the source; the newcomer of the same name is refused
    assert len(both) == 2 and both == {accepted, foreign} and pub.get_subscription_count() >= 1


def test_controller_refuses_foreign_joint_states_and_commands_zero(ros) -> None:
    cmds: list[list[float]] = []
    ros.probe.create_subscription(Float64MultiArray, 'effort_command', lambda m: cmds.append(list(m.data)), 1000)

    def state() -> JointState:
        return JointState(name=['joint1', 'joint2'], position=[0.0, 0.0], velocity=[0.0, 0.0],
                          header=_header(ctrl))

    def reference() -> JointTrajectory:
        return JointTrajectory(header=_header(ctrl), joint_names=['joint1', 'joint2'],
                               points=[JointTrajectoryPoint(positions=[0.1, 0.1], velocities=[0.0, 0.0])])

    # stepped by its timer: it goes on publishing, zeros (stepped by arriving states it would send none)
    ctrl = ros.node(PredictorController, {'controller': 'pd', 'state_timeout': 1.0, 'reference_timeout': 1.0,
                                          'trigger': 'timer'}, any_source=False)
    _sender(ros, 'plant_sim', 'joint_states', state)
    _sender(ros, 'trajectory_generator', 'reference', reference)
    assert ros.spin_until(lambda: cmds and cmds[-1] != [0.0, 0.0], 5.0)
    _sender(ros, 'rogue', 'joint_states', state, qos=qos_profile_sensor_data)
    assert ros.spin_until(lambda: ctrl.sources.blocked is not None, 5.0)
    n = len(cmds)
    assert ros.spin_until(lambda: len(cmds) > n + 30, 5.0)
    assert all(c == [0.0, 0.0] for c in cmds[n + 1:])
    rogue = _gid(ros, 'joint_states', 'rogue')
    assert rogue in ctrl.sources.blocked and ctrl.sources.watches['state_source'].refused > 0
    assert ctrl.sources.watches['reference_source'].refused == 0  # the reference's source is another watch


def _header(node):
    from std_msgs.msg import Header

    return Header(stamp=node.get_clock().now().to_msg())


def test_a_source_that_is_not_a_node_name_is_refused_naming_the_parameter(ros) -> None:
    plant = ros.node(PlantSim, {})
    res = plant.set_parameters([Parameter('command_source', value='not a name')])[0]
    assert not res.successful and 'command_source must be empty, a node name' in res.reason
    assert plant.params['command_source'] == ''
    with pytest.raises(ConfigError, match='command_source'):
        ros.node(PlantSim, {'command_source': 'a/b c'}, node_name='plant2')


def test_relay_refuses_a_foreign_input_publisher_and_relays_nothing_from_then_on(ros) -> None:
    from delay_control.nodes.delay_relay import DelayRelay

    out: list[list[float]] = []
    ros.probe.create_subscription(Float64MultiArray, 'output', lambda m: out.append(list(m.data)), 1000)
    relay = ros.node(DelayRelay, {'delay': 0.0}, any_source=False)
    assert relay.params['input_source'] == 'predictor_controller'
    _sender(ros, 'predictor_controller', 'input', lambda: Float64MultiArray(data=[1.0, 2.0]))
    assert ros.spin_until(lambda: len(out) > 20, 5.0)
    _sender(ros, 'rogue', 'input', lambda: Float64MultiArray(data=[30.0, 5.0]), qos=qos_profile_sensor_data)
    assert ros.spin_until(lambda: relay.sources.blocked is not None, 5.0)
    ros.spin_for(0.1)  # whatever was relayed before the find has arrived
    n, relayed = len(out), relay.counters['relayed']
    watch = relay.sources.watches['input_source']
    refused = watch.refused
    assert ros.spin_until(lambda: watch.refused > refused + 50, 5.0)
    assert relay.counters['relayed'] == relayed and len(out) == n  # nothing relayed since
    assert [30.0, 5.0] not in out
    assert _gid(ros, 'input', 'rogue') in relay.sources.blocked or 'not named yet' in relay.sources.blocked


@pytest.mark.parametrize('lockstep', [True, False])
def test_what_comes_before_the_graph_names_its_writer_waits_if_reliable_else_is_refused(ros, lockstep) -> None:
    """A DDS match comes before the graph's news of it; a lockstep (reliable) input that came then is a
    step of the loop: it waits for the verdict and is passed on in order; a wall-clock one is refused."""
    from delay_control.nodes.delay_relay import DelayRelay
    from delay_control.nodes.qos import QOS_LOCKSTEP, QOS_PUB

    out: list[list[float]] = []
    ros.probe.create_subscription(Float64MultiArray, 'output', lambda m: out.append(list(m.data)),
                                  QOS_LOCKSTEP if lockstep else qos_profile_sensor_data)
    relay = ros.node(DelayRelay, {'delay': 0.0, 'lockstep': lockstep}, any_source=False)
    watch = relay.sources.watches['input_source']
    relay.get_publishers_info_by_topic = lambda _topic: []  # the graph lags the match
    sender = ros.add(Node('predictor_controller', namespace=ros.namespace, context=ros.context))
    pub = sender.create_publisher(Float64MultiArray, 'input', QOS_LOCKSTEP if lockstep else QOS_PUB)
    assert ros.spin_until(lambda: pub.get_subscription_count() >= 1, 5.0)
    for i in range(20):
        pub.publish(Float64MultiArray(data=[float(i), 0.0]))
        ros.spin_for(0.005)
    assert ros.spin_until(lambda: relay.counters['received'] + watch.refused + len(watch._held) >= 20, 5.0)
    ros.spin_for(0.6)  # a backstop check or more: the graph still shows no writer
    assert relay.counters['received'] == 0 and out == []
    assert (len(watch._held), watch.refused) == ((20, 0) if lockstep else (0, 20))
    del relay.get_publishers_info_by_topic  # the graph names the writer: the next check settles it
    ros.spin_until(lambda: len(out) >= 20, 2.0)
    if lockstep:
        assert out == [[float(i), 0.0] for i in range(20)] and (watch.refused, watch.waited) == (0, 20)
        assert watch.values()['input_source.waited'] == 20
    else:
        ros.spin_for(0.6)
        assert out == [] and relay.counters['received'] == 0


def test_what_waited_for_the_verdict_is_refused_when_its_writer_is_foreign(ros) -> None:
    from delay_control.nodes.delay_relay import DelayRelay
    from delay_control.nodes.qos import QOS_LOCKSTEP

    out: list[list[float]] = []
    ros.probe.create_subscription(Float64MultiArray, 'output', lambda m: out.append(list(m.data)), QOS_LOCKSTEP)
    relay = ros.node(DelayRelay, {'delay': 0.0, 'lockstep': True}, any_source=False)
    watch = relay.sources.watches['input_source']
    relay.get_publishers_info_by_topic = lambda _topic: []
    rogue = ros.add(Node('rogue', namespace=ros.namespace, context=ros.context))
    pub = rogue.create_publisher(Float64MultiArray, 'input', QOS_LOCKSTEP)
    assert ros.spin_until(lambda: pub.get_subscription_count() >= 1, 5.0)
    for i in range(5):
        pub.publish(Float64MultiArray(data=[30.0, float(i)]))
    assert ros.spin_until(lambda: len(watch._held) == 5, 5.0)
    del relay.get_publishers_info_by_topic
    assert ros.spin_until(lambda: relay.sources.blocked is not None, 2.0)
    ros.spin_for(0.1)
    assert out == [] and relay.counters['received'] == 0 and watch.refused == 5 and not watch._held
