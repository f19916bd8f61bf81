"""The verdict on a topic's publishers (delay_control.sources), without ROS."""

from __future__ import annotations

from delay_control import params, sources, topics
from delay_control.sources import Endpoint, SourceCheck


def ep(node: str, gid: int) -> Endpoint:
    return sources.endpoint(node.rsplit('/', 1)[-1], node.rsplit('/', 1)[0] or '/', bytes([1, gid]))


def test_the_source_is_accepted_and_every_other_publisher_is_foreign_once() -> None:
    check = SourceCheck('/delay_relay')
    relay, rogue = ep('/delay_relay', 1), ep('/rogue', 2)
    assert check.update([relay]) == [] and check.accepted == relay
    assert check.update([relay, rogue]) == [rogue]
    assert check.update([relay, rogue]) == []  # reported once
    assert check.foreign == [rogue] and str(rogue) == '/rogue (gid 0102)'


def test_a_second_endpoint_of_the_source_s_name_is_foreign_and_a_restart_is_not() -> None:
    check = SourceCheck('/delay_relay')
    first, second = ep('/delay_relay', 1), ep('/delay_relay', 2)
    check.update([first])
    assert check.update([first, second]) == [second]
    # the source went and came back with a new endpoint: accepted (the impostor stays foreign)
    third = ep('/delay_relay', 3)
    assert check.update([third, second]) == [] and check.accepted == third


def test_an_endpoint_whose_node_is_not_known_yet_is_pending_not_judged() -> None:
    check = SourceCheck('/delay_relay')
    unknown = Endpoint(sources.qualify(sources.UNKNOWN_NODE, '/'), '01')
    assert check.update([unknown]) == [] and check.pending and check.accepted is None
    assert sources.endpoint(sources.UNKNOWN_NODE, sources.UNKNOWN_NAMESPACE, b'\x01').known is False


def test_an_empty_source_accepts_any_publisher() -> None:
    check = SourceCheck('')
    assert check.update([ep('/rogue', 2), ep('/other', 3)]) == [] and not check.foreign


def test_names_relative_to_the_namespace_and_the_parameter_check() -> None:
    assert sources.qualify('delay_relay', '/arm1') == '/arm1/delay_relay'
    assert sources.qualify('/x/delay_relay', '/arm1') == '/x/delay_relay'
    assert sources.qualify('', '/arm1') == ''
    for good in ('', 'delay_relay', '/arm1/delay_relay', 'ns/joint_state_broadcaster'):
        assert sources.check_name(good) is None, good
    for bad in ('a b', '/', 'x/', '1abc', 'a-b'):
        assert sources.check_name(bad) is not None, bad
        assert params.check('plant_sim', {'command_source': bad}), bad


def test_every_watched_source_is_a_declared_parameter_defaulting_to_the_registry_s_publisher() -> None:
    for w in sources.WATCHED:
        p = params.param(w.node, w.param)
        assert p.default == w.topic.publisher and not p.read_only
        assert w.node in w.topic.subscribers
    assert {w.param for w in sources.watched('predictor_controller')} == {'state_source', 'reference_source'}


def test_expected_sources_of_a_configuration() -> None:
    got = sources.expected_sources({'plant_sim': {'command_source': ''},
                                    'predictor_controller': {'state_source': 'joint_state_broadcaster'}})
    assert got[topics.APPLIED.resolved] == ''
    assert got['/joint_states'] == '/joint_state_broadcaster'
    assert got['/effort_command'] == '/predictor_controller' and got['/clock'] == '/plant_sim'
    assert got['/reference'] == '/trajectory_generator'


def test_foreign_by_topic_names_what_a_bag_s_record_shows() -> None:
    pubs = {'/effort_controller/commands': [ep('/delay_relay', 1), ep('/rogue', 2)],
            '/joint_states': [ep('/plant_sim', 3)], '/diagnostics': [ep('/anything', 4)]}
    found = sources.foreign_by_topic(pubs, sources.expected_sources(None))
    assert found == {'/effort_controller/commands': [ep('/rogue', 2)]}


def test_writer_chains_split_interleaved_sequence_numbers() -> None:
    # what a SingleThreadedExecutor's MessageInfo shows with two writers (measured: 1..7, 1, 8, 2, 9, ...)
    seqs = [*range(1, 8), *[x for pair in zip(range(1, 14), range(8, 21)) for x in pair]]
    chains = sources.writer_chains(seqs)
    assert sorted((c[0], c[1], c[2]) for c in chains) == [(1, 13, 13), (1, 20, 20)]
    assert sources.writer_chains([5, 6, 9, 10]) == [[5, 10, 4]]  # a lost message leaves a gap, one writer


def test_the_orchestrator_tells_the_source_s_writer_by_its_published_count() -> None:
    from delay_control.run.graph_watch import GraphWatch

    class Sup:
        seqs = {'/effort_controller/commands': [1094, 1, 1095, 2, 1096, 3, 4, 1097]}

    watch = GraphWatch(Sup(), {}, print)
    got = watch.counts({'/effort_controller/commands': 1100})['/effort_controller/commands']
    assert (got['source'], got['foreign'], got['writers']) == (4, 4, 2)
    # its count came late (the machine was loaded): the run closest below it is still the source's
    late = watch.counts({'/effort_controller/commands': 1700})['/effort_controller/commands']
    assert (late['source'], late['foreign']) == (4, 4) and 'closest below' in late['source_told_by']
    # a run numbered beyond the source's count cannot be the source's
    low = watch.counts({'/effort_controller/commands': 1000})['/effort_controller/commands']
    assert (low['source'], low['foreign'], low['chains'][0]['first']) == (4, 4, 1094)
    assert watch.counts({'/effort_controller/commands': 0})['/effort_controller/commands']['foreign'] == 8


def test_the_orchestrator_s_witness_counts_until_every_writer_the_graph_shows_was_heard() -> None:
    """Its counting subscription matched is not enough: a writer sends to it once its own side matched it."""
    from delay_control.run.graph_watch import GraphWatch

    topic = '/joint_states'

    class Sup:
        def __init__(self) -> None:
            self.seqs: dict[str, list[int]] = {}
            self.spins = 0

        def publishers(self, _topic: str) -> list[sources.Endpoint]:
            return [ep('/joint_state_broadcaster', 1), ep('/rogue', 2)]

        def count(self, t: str, _msgtype: str) -> None:
            self.seqs.setdefault(t, [])

        def count_publishers(self, _topic: str) -> int:
            return 2

        def spin(self, _seconds: float) -> None:  # the drive's messages at once, the rogue's from the 5th spin on
            self.spins += 1
            self.seqs[topic].append(7000 + self.spins)
            if self.spins >= 5:
                self.seqs[topic].append(self.spins - 4)

        def stop_counting(self) -> None:
            pass

        def call(self, _service: str, _timeout: float) -> None:
            return None

    sup = Sup()
    watch = GraphWatch(sup, {topic: '/joint_state_broadcaster'}, lambda _line: None)
    watch.poll(force=True)
    assert not watch.heard_all(topic)
    watch.witness(sup.spin, window=0.05)
    assert watch.heard_all(topic)
    got = watch.counts({})[topic]
    assert got['writers'] == 2 and got['foreign'] > 0


def test_the_bag_s_record_judges_every_publisher_and_takes_what_the_run_found() -> None:
    seen = {'/effort_controller/commands': {'01': ('/delay_relay', 10), '02': ('/rogue', 20)}}
    text = sources.publishers_record(seen, None)
    assert sources.foreign_in_record(text) == [{'topic': '/effort_controller/commands', 'node': '/rogue', 'gid': '02',
                                                'first_seen_ns': 20, 'expected': '/delay_relay'}]
    # the recorder had not seen a second one the run found: added, once
    found = [{'topic': '/joint_states', 'node': '/other', 'gid': '03'}, {'topic': '/effort_controller/commands',
                                                                          'node': '/rogue', 'gid': '02'}]
    merged = sources.foreign_in_record(sources.merged_record(text, found, {}))
    assert [(f['topic'], f['node']) for f in merged] == [('/effort_controller/commands', '/rogue'),
                                                         ('/joint_states', '/other')]
    assert sources.foreign_in_record(None) is None and sources.foreign_in_record('not json') is None


def test_an_unnamed_second_endpoint_is_foreign_at_once_and_named_later() -> None:
    check = SourceCheck('/delay_relay')
    relay = ep('/delay_relay', 1)
    check.update([relay])
    unnamed = Endpoint(sources.qualify(sources.UNKNOWN_NODE), '0202')
    assert check.update([relay, unnamed]) == [unnamed] and not check.pending
    named = Endpoint('/rogue', '0202')
    assert check.update([relay, named]) == [] and check.foreign == [named]

    # judged again as the run expected in the end (an external drive's source, found at start)
    drive = {'/joint_states': {'04': ('/joint_state_broadcaster', 5)}}
    text = sources.publishers_record(drive, {'predictor_controller': {'state_source': ''}})
    assert sources.foreign_in_record(text)[0]['node'] == '/joint_state_broadcaster'  # against plant_sim
    rejudged = sources.merged_record(text, [], {'/joint_states': '/joint_state_broadcaster'})
    assert sources.foreign_in_record(rejudged) == []
