"""A drive on another computer: the drive and the stack in two network namespaces, one veth pair between them.

Each namespace stands for a computer: its own loopback, one veth end with a /30 address, no route anywhere
else, and its own /dev/shm (``ip netns exec`` gives each command a mount namespace of its own; a tmpfs on
/dev/shm there keeps Fast DDS's shared-memory transport from joining the two "computers" behind the network's
back).  Discovery is Fast DDS's with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and on the stack's side
``ROS_STATIC_PEERS`` = the drive's address (the drive has no peer: a participant answers one that announced
itself): announcements go to 127.0.0.1 and to that peer only, never multicast, so every packet of the test
stays on its own veth pair.  The stack finds the drive only because ``run --plant external`` keeps the
user's discovery settings (with ``--discovery local`` this test fails: nothing connects).  The namespaces
are removed after the test, also when it fails; every process in them is ended by pid first.  Without root
or iproute2 the test skips and says why.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from delay_control.bag import open_bag
from delay_control.ros_env import ros_environ

from run_procs import Drive, orchestrate, write_config  # noqa: F401 - fixtures

DURATION = 10.0
#: A private shared-memory directory per "computer", then the command.
PRIVATE_SHM = ['sh', '-c', 'mount -t tmpfs tmpfs /dev/shm && exec "$@"', 'sh']


@dataclass
class Side:
    """One namespace: its name, its veth end and address."""

    ns: str
    dev: str
    addr: str

    def prefix(self) -> list[str]:
        """Run a command in this namespace with a /dev/shm of its own."""
        return ['ip', 'netns', 'exec', self.ns, *PRIVATE_SHM]

    def ip(self, *args: str) -> str:
        """``ip -n NS ARGS``; its output."""
        return subprocess.run(['ip', '-n', self.ns, *args], check=True, capture_output=True, text=True).stdout

    def stats(self) -> dict[str, int]:
        """The veth end's byte counters."""
        (link,) = json.loads(self.ip('-s', '-j', 'link', 'show', self.dev))
        return {'rx': link['stats64']['rx']['bytes'], 'tx': link['stats64']['tx']['bytes']}


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(['ip', *args], capture_output=True, text=True)


def _end_processes_in(ns: str) -> None:
    """SIGKILL, by pid, every process still in namespace ``ns``."""
    r = _ip('netns', 'pids', ns)
    for pid in r.stdout.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (OSError, ValueError):
            pass


@pytest.fixture
def two_computers() -> Iterator[tuple[Side, Side]]:
    """Two network namespaces joined by a veth pair (10.231.0.1/30 and .2/30); removed at the end."""
    if os.geteuid() != 0:
        pytest.skip('creating network namespaces needs root (ip netns add)')
    if shutil.which('ip') is None:
        pytest.skip('iproute2 is not installed (no "ip" command): cannot create network namespaces')
    tag = str(os.getpid())
    drive, stack = Side(f'dcdrv{tag}', f'dcdv{tag}', '10.231.0.1'), Side(f'dcstk{tag}', f'dcsv{tag}', '10.231.0.2')
    made: list[str] = []
    try:
        for side in (drive, stack):
            r = _ip('netns', 'add', side.ns)
            if r.returncode != 0:
                pytest.skip(f'cannot create a network namespace here: ip netns add: {r.stderr.strip()}')
            made.append(side.ns)
        r = _ip('link', 'add', drive.dev, 'netns', drive.ns, 'type', 'veth',
                'peer', 'name', stack.dev, 'netns', stack.ns)
        if r.returncode != 0:
            pytest.skip(f'cannot create a veth pair here: {r.stderr.strip()}')
        for side in (drive, stack):
            side.ip('addr', 'add', f'{side.addr}/30', 'dev', side.dev)
            side.ip('link', 'set', 'lo', 'up')
            side.ip('link', 'set', side.dev, 'up')
        r = subprocess.run(['ip', 'netns', 'exec', drive.ns, *PRIVATE_SHM, 'true'], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f'cannot give a namespace its own /dev/shm: {r.stderr.strip()}')
        yield drive, stack
    finally:
        for ns in made:
            _end_processes_in(ns)
        for ns in made:
            _ip('netns', 'del', ns)
        assert not set(made) & set(_ip('netns', 'list').stdout.split()), 'a namespace was left behind'


def test_the_stack_reaches_a_drive_on_another_computer_through_static_peers(two_computers, orchestrate,
                                                                           tmp_path) -> None:
    drive_side, stack_side = two_computers
    for side in two_computers:  # nothing routed anywhere but the other end of the veth
        routes = [line for line in side.ip('route', 'show').splitlines() if line.strip()]
        assert len(routes) == 1 and routes[0].startswith('10.231.0.0/30 dev ' + side.dev), routes
        assert 'default' not in side.ip('-6', 'route', 'show')
    dom = int(os.environ['ROS_DOMAIN_ID'])
    # what this test is about is the way to the drive, not the loop's timing: in this topology (the
    # control process beside a drive over a veth) the generator's timer now and then stalls for
    # hundreds of ms (README, Open points), which input_loss_abort would make a failed run
    config = write_config(tmp_path / 'netns.yaml', predictor_controller={'torque_policy': 'clamp',
                                                                         'input_loss_abort': 0.0})

    def env(peers: str) -> dict[str, str]:
        base = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': peers}
        return ros_environ(dom, base, 'user')

    # the robot PC has no peer of its own (localhost only): only the peer the stack keeps connects the two
    drive = Drive(tmp_path, prefix=drive_side.prefix(), env=env(''))
    try:
        drive.wait_up()
        o = orchestrate('netns', '--config', str(config), '--plant', 'external', '--duration',
                        f'{DURATION:g}', prefix=stack_side.prefix(), env=env(drive_side.addr))
        code = o.wait(timeout=240)
        assert code == 0, o.text() + '\n--- drive ---\n' + drive.text()
        assert 'ROS_STATIC_PEERS=10.231.0.1' in o.text()  # the run says which settings it kept
    finally:
        report = drive.stop()
    traffic = drive_side.stats()
    s = o.summary()
    assert s['status'] == 'completed' and s['plant'] == 'external' and s['run_s'] >= DURATION
    assert s['lossless'] is True, s['messages']
    c = report['counters']
    assert c['commands'] > 1000 and c['dropped_non_finite'] == 0 and c['dropped_wrong_length'] == 0, c
    # the commands crossed the veth: every one that arrived is a UDP datagram of more than 50 bytes
    assert traffic['rx'] > 50 * c['commands'], (traffic, c)
    recorded = s['messages']['/joint_states']['recorded']  # the stack's recorder got these: the other way
    assert recorded > 1000 and traffic['tx'] > 50 * recorded, (traffic, recorded)
    # what the drive applied is what the stack sent
    bag = open_bag(o.out / 'bag')
    ours = {(float(a), float(b)) for a, b in bag.multi_array('/effort_controller/commands').data}
    applied = {(float(a), float(b)) for a, b in bag.joint_states('/joint_states', ['joint1', 'joint2']).effort}
    assert len(applied - {(0.0, 0.0)}) > 500 and applied - {(0.0, 0.0)} <= ours
