"""Every topic of the closed loop in one table: name, message type, QoS, publishing node, analysis role.

Pure data (no rclpy), so that the nodes, composition, the orchestrator, the recorder, the
summary and the analysis all read one place: the nodes turn :class:`Qos` into an rclpy
profile (:func:`delay_control.nodes.qos.profile`), the orchestrator into the recorder's spec.
Names are as the publishing node uses them: relative, except ``/clock`` and ``/diagnostics``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Qos:
    """A QoS profile as plain data (keep_last history)."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10


#: Wall-clock subscriptions: best effort matches reliable and best-effort publishers alike.
SUBSCRIBE = Qos(reliable=False, depth=10)
#: Wall-clock publishers: reliable matches both kinds of subscription; depth 1000 (1 s at 1 kHz)
#: resends what a stalled reliable subscriber (``ros2 bag record``, a user's own) missed (at 10 it lost
#: them after 10 ms).
PUBLISH = Qos(depth=1000)
#: Lockstep topics, at both ends: a lost message would stall the loop, and a node that joins late
#: still gets the first messages (at depth 100 one was lost in 100000 on a busy machine).
LOCKSTEP = Qos(transient_local=True, depth=1000)
#: ``/diagnostics``: rclpy's default profile of depth 10.
DEFAULT = Qos()


@dataclass(frozen=True)
class Topic:
    """One topic.

    Attributes:
        name: As the publishing node names it (relative unless it starts with ``/``; ``~/``: the node's own).
        type: Message type, ``pkg/msg/Name``.
        publisher: The node kind that publishes it (``*``: every node).
        subscribers: The node kinds a run needs subscribed to it (the recorder aside).
        role: What analysis calls it (``joint_states``, ``reference``, ``command``, ``applied``), or ``''``.
        wall: Its publishers' QoS on the wall clock.
        lockstep: Its publishers' QoS in lockstep (and its subscriptions' there).
        lockstep_only: Only a lockstep run has it.
    """

    name: str
    type: str
    publisher: str
    subscribers: tuple[str, ...] = ()
    role: str = ''
    wall: Qos = PUBLISH
    lockstep: Qos = LOCKSTEP
    lockstep_only: bool = False

    def qos(self, lockstep: bool) -> Qos:
        """The publishers' QoS."""
        return self.lockstep if lockstep else self.wall

    def sub_qos(self, lockstep: bool) -> Qos:
        """A loop node's subscription QoS (best effort on the wall clock)."""
        return self.lockstep if lockstep else SUBSCRIBE

    def record_qos(self, lockstep: bool) -> Qos:
        """The recorder's subscription QoS: best effort for the 1 kHz wall-clock streams, else the publishers'.

        A reliable reader makes every loop writer track its acknowledgements and resend to it: with the
        recorder best effort the composed loop took 13-20 % less CPU a tick, and a normal user's controller
        missed 35-50 % fewer deadlines (4 interleaved pairs of 20 s).  A stalled recorder is then covered by
        the shared-memory port's queue of the run's Fast DDS profile (:func:`delay_control.ros_env.dds_profile`),
        not by the writers' depth; the summary counts what it lost either way.  Transient-local topics
        (lockstep, step_info for replay) and ``/diagnostics`` stay as offered.
        """
        offered = self.qos(lockstep)
        return SUBSCRIBE if offered == PUBLISH else offered

    @property
    def resolved(self) -> str:
        """The name in the root namespace, as ``run`` records it (``~/x`` of node ``n``: ``/n/x``)."""
        if self.name.startswith('~/'):
            return f'/{self.publisher}/{self.name[2:]}'
        return self.name if self.name.startswith('/') else '/' + self.name


JOINT_STATES = Topic('joint_states', 'sensor_msgs/msg/JointState', 'plant_sim', ('predictor_controller',),
                     role='joint_states')
REFERENCE = Topic('reference', 'trajectory_msgs/msg/JointTrajectory', 'trajectory_generator',
                  ('predictor_controller',), role='reference')
COMMAND = Topic('effort_command', 'std_msgs/msg/Float64MultiArray', 'predictor_controller', ('delay_relay',),
                role='command')
#: ros2_control's effort forward_command_controller topic: the relay's delayed output, what the plant applies.
APPLIED = Topic('effort_controller/commands', 'std_msgs/msg/Float64MultiArray', 'delay_relay', ('plant_sim',),
                role='applied')
DIAGNOSTICS = Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', '*', wall=DEFAULT, lockstep=DEFAULT)
#: What each command was computed from (delay_control.step_log), batched, for replay.
STEP_INFO = Topic('~/step_info', 'std_msgs/msg/Int64MultiArray', 'predictor_controller', wall=LOCKSTEP)
CLOCK = Topic('/clock', 'rosgraph_msgs/msg/Clock', 'plant_sim', ('trajectory_generator',), lockstep_only=True)

#: Every topic of a run, in the order the recorder subscribes to them.
TOPICS = (JOINT_STATES, REFERENCE, COMMAND, APPLIED, DIAGNOSTICS, STEP_INFO, CLOCK)

#: Topics a run may leave out of its bag (``run --exclude-topics``): the summary needs neither.  The
#: relay's output is the controller's commands shifted by the delay (the relay's diagnostics and the
#: plant's reported effort measure it too); leaving it out saved the recorder a fifth of its work and,
#: on 2 cores, halved the worst loop stalls (bench figures in the README).
EXCLUDABLE = (APPLIED.resolved, STEP_INFO.resolved)

#: The relay's own topic names, and the remaps that put it between the controller and the plant.
RELAY_INPUT, RELAY_OUTPUT = 'input', 'output'
RELAY_REMAPS = ('-r', f'{RELAY_INPUT}:={COMMAND.name}', '-r', f'{RELAY_OUTPUT}:={APPLIED.name}')

#: Analysis roles: the default topic name and the message type of each
#: (what ``analysis.recording.TopicNames`` defaults to and ``ROLE_TYPES`` holds).
ROLE_NAMES = {t.role: t.name for t in TOPICS if t.role}
ROLE_TYPES = {t.role: t.type for t in TOPICS if t.role}
ROLES = tuple(ROLE_NAMES)
#: The command-line option naming each role's topic (the bag commands take it; analysis's errors name it).
ROLE_FLAGS = {role: f'--{role.replace("_", "-")}-topic' for role in ROLES}


def of_run(lockstep: bool) -> tuple[Topic, ...]:
    """The topics a run has (``/clock`` only in lockstep)."""
    return tuple(t for t in TOPICS if lockstep or not t.lockstep_only)
