"""Which discovery settings a run's processes get: the user's for a drive elsewhere, localhost otherwise.

Nothing here starts a ROS process: the orchestrator's set-up (``_prepare``) returns the environment its
children would get, and the test process's own environment is restored after each test.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import pytest

from delay_control.cli import main as cli_main
from delay_control.core.errors import ConfigError
from delay_control.ros_env import (ANNOUNCEMENT_PERIOD, FASTDDS_PROFILES_ENV, FASTDDS_TRANSPORTS_ENV,
                                   SHM_HEALTH_TIMEOUT_MS, SHM_PORT_QUEUE, SHM_SEGMENT_BYTES, DomainError,
                                   ros_environ, user_domain)
from delay_control.run.orchestrator import Orchestrator
from delay_control.run.plan import make_plan

PEER = '127.0.0.1'  # a static peer that stays on this machine


@pytest.fixture(autouse=True)
def _no_profile(monkeypatch):
    """No Fast DDS profiles file of the user's (each test sets its own); restored after."""
    monkeypatch.delenv(FASTDDS_PROFILES_ENV, raising=False)


def _child_env(tmp_path, name, **plan):
    lines: list[str] = []
    env = Orchestrator(make_plan(out=tmp_path / name, **plan), log=lines.append)._prepare()
    return env, lines


def test_an_external_run_keeps_the_users_domain_range_and_peers(tmp_path, monkeypatch) -> None:
    dom = os.environ['ROS_DOMAIN_ID']  # the session's own (test/conftest.py)
    monkeypatch.setenv('ROS_STATIC_PEERS', PEER)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    env, lines = _child_env(tmp_path, 'ext', plant='external')
    got = (env['ROS_DOMAIN_ID'], env['ROS_AUTOMATIC_DISCOVERY_RANGE'], env['ROS_STATIC_PEERS'])
    assert got == (dom, 'SUBNET', PEER)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'  # the orchestrator's own node too
    assert any(f'ROS_STATIC_PEERS={PEER}' in line and 'SUBNET' in line for line in lines), lines


def test_sim_runs_and_discovery_local_force_localhost_and_drop_the_peers(tmp_path, monkeypatch) -> None:
    for name, plan in (('sim', {}), ('ext_local', {'plant': 'external', 'discovery': 'local'})):
        monkeypatch.setenv('ROS_STATIC_PEERS', PEER)
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
        env, _ = _child_env(tmp_path, name, **plan)
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'ROS_STATIC_PEERS' not in env, name
        assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'ROS_STATIC_PEERS' not in os.environ


def test_a_sim_run_may_ask_for_the_users_discovery(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv('ROS_STATIC_PEERS', PEER)
    env, _ = _child_env(tmp_path, 'sim_user', discovery='user')
    assert env['ROS_STATIC_PEERS'] == PEER and make_plan(discovery='user').stored_config()['run']['discovery'] == 'user'
    assert make_plan().discovery == 'local' and make_plan(plant='external').discovery == 'user'
    with pytest.raises(ConfigError, match='--discovery'):
        make_plan(discovery='lan')


@pytest.mark.parametrize(('var', 'value', 'needle'), [
    ('ROS_DOMAIN_ID', 'seven', 'ROS_DOMAIN_ID'),
    ('ROS_DOMAIN_ID', '150', 'ROS_DOMAIN_ID'),
    ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'OFF', 'ROS_STATIC_PEERS'),
    ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'subnet', 'ROS_AUTOMATIC_DISCOVERY_RANGE'),
])
def test_user_settings_ros_would_refuse_or_misread_are_refused_before_anything_starts(
        tmp_path, monkeypatch, capsys, var, value, needle) -> None:
    monkeypatch.setenv(var, value)
    with pytest.raises(DomainError, match=needle):
        user_domain()
    code = cli_main(['run', '--plant', 'external', '--out', str(tmp_path / 'bad')])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / 'bad' / 'pids.json').exists()  # nothing was started


def test_an_unset_domain_is_the_ros_default_zero_and_local_environ_keeps_its_meaning() -> None:
    assert user_domain({})[0] == 0 and 'unset' in user_domain({})[1]
    base = {'ROS_STATIC_PEERS': PEER, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'X': '1'}
    local = ros_environ(5, base)
    assert local['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'ROS_STATIC_PEERS' not in local
    assert local['ROS_DOMAIN_ID'] == '5' and local['X'] == '1'
    user = ros_environ(5, base, 'user')
    assert user['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET' and user['ROS_STATIC_PEERS'] == PEER


def test_every_process_of_a_run_gets_its_fast_dds_profile_announcing_often_and_the_users_own_wins(
        tmp_path, monkeypatch) -> None:
    """A newcomer (an intruder) is found within the announcement period: the run's processes announce often."""
    for name, plan in (('sim', {}), ('ext', {'plant': 'external'})):
        env, _ = _child_env(tmp_path, name, **plan)
        path = tmp_path / name / 'fastdds_profile.xml'
        assert env[FASTDDS_PROFILES_ENV] == str(path.resolve())
        assert FASTDDS_PROFILES_ENV not in os.environ  # this process's participant reads it as it is made (run())
        ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
        profile = ET.parse(path).getroot().find('f:participant', ns)
        assert profile.get('is_default_profile') == 'true'
        period = profile.find('f:rtps/f:builtin/f:discovery_config/f:leaseAnnouncement', ns)
        sec, nanosec = (int(period.find(f'f:{k}', ns).text) for k in ('sec', 'nanosec'))
        assert sec + nanosec * 1e-9 == pytest.approx(ANNOUNCEMENT_PERIOD)
        # the built-in pair as Fast DDS would make it, the shared memory sized (test_run_shm: it is read)
        rtps = profile.find('f:rtps', ns)
        assert rtps.find('f:useBuiltinTransports', ns).text == 'false'
        used = [e.text for e in rtps.findall('f:userTransports/f:transport_id', ns)]
        kinds = {d.find('f:transport_id', ns).text: d
                 for d in ET.parse(path).getroot().findall('f:transport_descriptors/f:transport_descriptor', ns)}
        assert sorted(kinds[u].find('f:type', ns).text for u in used) == ['SHM', 'UDPv4']
        udp = next(kinds[u] for u in used if kinds[u].find('f:type', ns).text == 'UDPv4')
        assert [c.tag.split('}')[1] for c in udp] == ['transport_id', 'type']  # every interface: a drive elsewhere
        shm_ = next(kinds[u] for u in used if kinds[u].find('f:type', ns).text == 'SHM')
        assert int(shm_.find('f:port_queue_capacity', ns).text) == SHM_PORT_QUEUE
        assert int(shm_.find('f:segment_size', ns).text) == SHM_SEGMENT_BYTES
        assert int(shm_.find('f:healthy_check_timeout_ms', ns).text) == SHM_HEALTH_TIMEOUT_MS
    # where the environment chooses the transports (a container without shared /dev/shm), they are its
    monkeypatch.setenv(FASTDDS_TRANSPORTS_ENV, 'UDPv4')
    env, _ = _child_env(tmp_path, 'udp')
    root = ET.parse(tmp_path / 'udp' / 'fastdds_profile.xml').getroot()
    assert root.find('f:transport_descriptors', ns) is None
    assert root.find('f:participant/f:rtps/f:userTransports', ns) is None
    assert root.find('f:participant/f:rtps/f:builtin/f:discovery_config/f:leaseAnnouncement', ns) is not None
    monkeypatch.delenv(FASTDDS_TRANSPORTS_ENV)
    own = tmp_path / 'users.xml'
    monkeypatch.setenv(FASTDDS_PROFILES_ENV, str(own))
    env, _ = _child_env(tmp_path, 'users', plant='external')
    assert env[FASTDDS_PROFILES_ENV] == str(own) and not (tmp_path / 'users' / 'fastdds_profile.xml').exists()
