"""The topic registry: what analysis reads by role is what the registry says the nodes publish."""

from __future__ import annotations

from delay_control import topics
from delay_control.analysis.recording import ROLE_TYPES, TopicNames


def test_roles_are_the_analysis_defaults() -> None:
    # analysis.recording can take its TopicNames defaults and ROLE_TYPES from the registry
    assert topics.ROLE_TYPES == ROLE_TYPES
    names = TopicNames()
    assert topics.ROLE_NAMES == {role: names.name(role) for role in ROLE_TYPES}
    assert topics.ROLES == ('joint_states', 'reference', 'command', 'applied')


def test_recorded_names_are_the_documented_ones() -> None:
    assert [t.resolved for t in topics.of_run(lockstep=True)] == [
        '/joint_states', '/reference', '/effort_command', '/effort_controller/commands', '/diagnostics',
        '/predictor_controller/step_info', '/clock']
    assert '/clock' not in [t.resolved for t in topics.of_run(lockstep=False)]


def test_relay_remaps_put_the_relay_between_controller_and_plant() -> None:
    assert topics.RELAY_REMAPS == ('-r', 'input:=effort_command', '-r', 'output:=effort_controller/commands')


def test_wall_clock_subscriptions_are_best_effort_and_lockstep_is_reliable_transient_local() -> None:
    assert not topics.JOINT_STATES.sub_qos(lockstep=False).reliable
    assert topics.JOINT_STATES.qos(lockstep=False) == topics.Qos(reliable=True, transient_local=False, depth=1000)
    for t in topics.TOPICS:
        if t is not topics.DIAGNOSTICS:
            assert t.qos(lockstep=True) == topics.Qos(reliable=True, transient_local=True, depth=1000), t.name


def test_the_recorder_reads_the_loop_s_wall_clock_streams_best_effort_and_the_rest_as_offered() -> None:
    streams = {topics.JOINT_STATES, topics.REFERENCE, topics.COMMAND, topics.APPLIED}
    for t in topics.TOPICS:
        assert t.record_qos(lockstep=True) == t.qos(lockstep=True), t.name  # a lost lockstep message stalls
    for t in topics.of_run(lockstep=False):
        wall = t.record_qos(lockstep=False)
        assert wall.reliable is (t not in streams), t.name
        assert wall.transient_local == t.qos(lockstep=False).transient_local, t.name
    assert topics.STEP_INFO.record_qos(lockstep=False).reliable  # replay needs every batch
