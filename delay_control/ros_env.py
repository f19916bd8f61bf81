"""The environment every ROS process we start runs in (no rclpy import).

``local`` discovery (tests, CI, the default): ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, no static peers, and
a ``ROS_DOMAIN_ID`` of its own per run (:func:`claim_domain`, by ``flock``).  ``user`` discovery, for a drive
on another computer, keeps the user's settings (:func:`user_domain` checks them).  Details: ``doc/tools.md``.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from delay_control.core.errors import DelayControlError

#: Usable ROS domain IDs on Linux (ports stay below 32768 for 0-101).
DOMAIN_RANGE = range(1, 102)
#: How a run finds its peers (see the module doc).
DISCOVERY = ('local', 'user')
#: What rcl accepts in ROS_AUTOMATIC_DISCOVERY_RANGE (OFF is refused for a run: see the module doc).
RANGES = ('SUBNET', 'LOCALHOST', 'SYSTEM_DEFAULT')
#: ROS domain IDs rcl accepts on Linux (0-101 and 215-232 keep the ports valid).
USER_DOMAINS = (*range(0, 102), *range(215, 233))
_held: dict[int, int] = {}  # domain -> the open lock file's descriptor (the flock goes with the process)
#: The lock directory's mode: every user claims in one directory (two users must never share a domain),
#: and the sticky bit keeps each user's lock files from being removed by the others.
LOCK_DIR_MODE = 0o1777


class DomainError(DelayControlError):
    """No free ROS domain ID is left."""


def _lock_dir() -> Path:
    path = Path(os.environ.get('DELAY_CONTROL_LOCK_DIR', tempfile.gettempdir())) / 'delay_control-domains'
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.mkdir(exist_ok=True)
        info = path.stat()
        if info.st_mode & 0o7777 != LOCK_DIR_MODE and info.st_uid == os.geteuid():
            os.chmod(path, LOCK_DIR_MODE)  # after mkdir (the umask would leave 0755), or a dir an older version made
    except OSError as err:
        raise DomainError(f'cannot make the ROS domain lock directory {path}: {err.strerror} '
                          '(set DELAY_CONTROL_LOCK_DIR to a writable directory)') from None
    return path


def _open_lock(path: Path) -> int | None:
    """Open ``path`` for a ``flock``, made 0666 if missing; ``None`` if this user may not create it.

    Read-only and without ``O_CREAT`` when it exists: the file may be another user's
    (``fs.protected_regular`` refuses ``O_CREAT`` on it in a sticky world-writable directory),
    and ``flock`` needs no write access.
    """
    while True:
        try:
            return os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except FileNotFoundError:
            pass
        except PermissionError:  # not readable by this user (an older version's mode): not ours to claim
            return None
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:  # another process made it just now: open that one
            continue
        except PermissionError:  # a directory this user may not write to
            return None
        os.fchmod(fd, 0o666)  # the umask took some bits off: every user must be able to open it
        return fd


def claim_domain(preferred: int | None = None) -> int:
    """Claim a free domain ID for this process and return it (held until the process ends).

    Raises:
        DomainError: Every domain is held, or none is free that this user may lock (the
            message names the directory and the fix).

    """
    order = list(DOMAIN_RANGE)
    if preferred is not None and preferred in DOMAIN_RANGE:
        order.remove(preferred)
        order.insert(0, preferred)
    else:
        # start at a pid-dependent place: fewer collisions to skip over
        start = os.getpid() % len(order)
        order = order[start:] + order[:start]
    where = _lock_dir()
    refused = 0
    for dom in order:
        if dom in _held:
            continue
        fd = _open_lock(where / f'{dom}.lock')
        if fd is None:
            refused += 1
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held[dom] = fd
        return dom
    if refused:
        raise DomainError(f'no free ROS domain ID in {DOMAIN_RANGE.start}-{DOMAIN_RANGE.stop - 1} that this user may '
                          f'lock: {refused} of the lock files in {where} cannot be made or opened (a directory an '
                          f'older version made, not writable for every user): its owner or root can fix it with '
                          f'"chmod 1777 {where}"')
    raise DomainError(f'no free ROS domain ID in {DOMAIN_RANGE.start}-{DOMAIN_RANGE.stop - 1}')


def user_domain(base: dict[str, str] | None = None) -> tuple[int, str]:
    """The user's domain and discovery settings, checked: ``(domain, a line that says what they are)``.

    Raises:
        DomainError: A value ROS would refuse or misread, or ``OFF``; the message names the variable.

    """
    env = os.environ if base is None else base
    given = env.get('ROS_DOMAIN_ID', '').strip()
    try:
        dom = int(given) if given else 0
    except ValueError:
        dom = -1
    if dom not in USER_DOMAINS:
        raise DomainError(f'ROS_DOMAIN_ID must be an integer in 0-101 or 215-232, got {given!r}')
    rng = env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '')
    if rng == 'OFF':
        raise DomainError('ROS_AUTOMATIC_DISCOVERY_RANGE=OFF discovers nothing, not even the run\'s own nodes: '
                          'use LOCALHOST with ROS_STATIC_PEERS=<the drive\'s address>, or SUBNET')
    if rng not in ('', *RANGES):
        raise DomainError(f'ROS_AUTOMATIC_DISCOVERY_RANGE must be one of {", ".join(RANGES)} (or unset), got {rng!r}')
    peers = env.get('ROS_STATIC_PEERS', '')
    text = (f'ROS_DOMAIN_ID={dom}{"" if given else " (unset: ROS default)"}, '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={rng or "SUBNET (unset: ROS default)"}, '
            f'ROS_STATIC_PEERS={peers or "(none)"}')
    return dom, text


def ros_environ(domain_id: int, base: dict[str, str] | None = None, discovery: str = 'local') -> dict[str, str]:
    """Return an environment for a child ROS process on ``domain_id``.

    ``local``: discovery on localhost only, no static peers.  ``user``: the user's range and
    peers as they are (``domain_id`` from :func:`user_domain`).
    """
    if discovery not in DISCOVERY:
        raise ValueError(f'discovery must be one of {DISCOVERY}, got {discovery!r}')
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    if discovery == 'local':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        env.pop('ROS_STATIC_PEERS', None)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


#: Fast DDS's variable naming an XML profiles file (read once, when a process makes its first participant).
FASTDDS_PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: Fast DDS's variable choosing the built-in transports (``UDPv4`` where containers share no ``/dev/shm``).
FASTDDS_TRANSPORTS_ENV = 'FASTDDS_BUILTIN_TRANSPORTS'
#: How often a run's participants announce themselves, s (Fast DDS's default: 3 s).
ANNOUNCEMENT_PERIOD = 0.2
#: The run's shared-memory transport: each reader's port queue, messages (Fast DDS's default: 512) ...
SHM_PORT_QUEUE = 8192
#: ... each participant's segment, bytes (default 512 KiB): the buffers a held-up reader's queue still points to ...
SHM_SEGMENT_BYTES = 8 * 1024 * 1024
#: ... and how long a reader may not read before its port is judged dead, ms (default 1000).
SHM_HEALTH_TIMEOUT_MS = 5000
_TRANSPORTS = """  <transport_descriptors>
    <transport_descriptor>
      <transport_id>delay_control_shm</transport_id>
      <type>SHM</type>
      <segment_size>{segment}</segment_size>
      <port_queue_capacity>{queue}</port_queue_capacity>
      <healthy_check_timeout_ms>{health}</healthy_check_timeout_ms>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>delay_control_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
"""
_USE_TRANSPORTS = """      <userTransports>
        <transport_id>delay_control_shm</transport_id>
        <transport_id>delay_control_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
"""
_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- a delay_control run's participants: delay_control.ros_env.dds_profile -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
{transports}  <participant profile_name="delay_control_run" is_default_profile="true">
    <rtps>
{use}      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>{nanosec}</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
"""


def dds_profile(path: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """Write the run's Fast DDS participant profile to ``path``; the variables that make a process read it.

    Discovery: a participant finds a newcomer's endpoints up to its own announcement period late (3 s
    by default), and a foreign publisher can come and go in that time: its messages are counted, and
    it is judged, only once the watching process has found it.  ``bench/bench_discovery.py`` (4
    watchers, a newcomer with default settings, 16 sightings each way): defaults 10 of 16 within 400
    ms, worst 2.75 s; every :data:`ANNOUNCEMENT_PERIOD` 16 of 16, worst 0.38 s.

    Transports: the built-in pair (shared memory, UDPv4 on every interface, so a drive on another
    host is found as before), the shared memory sized for a recorder held up by the machine.  With
    Fast DDS's defaults a recorder that did not read for 1-2 s had its port judged dead, and the loop's
    writers made it anew over and over: the loop stalled up to 250 ms and 3 of 9 runs held up 1.8 s
    ended at the torque limit.  Left out where the environment chooses the transports
    (:data:`FASTDDS_TRANSPORTS_ENV`).

    ``{}`` when the environment names a profiles file of its own (the user's settings win; that process
    then discovers and transports as they say).
    """
    env = os.environ if base is None else base
    if env.get(FASTDDS_PROFILES_ENV):
        return {}
    own = not env.get(FASTDDS_TRANSPORTS_ENV)
    path.write_text(_PROFILE.format(
        nanosec=int(ANNOUNCEMENT_PERIOD * 1e9),
        transports=_TRANSPORTS.format(segment=SHM_SEGMENT_BYTES, queue=SHM_PORT_QUEUE,
                                      health=SHM_HEALTH_TIMEOUT_MS) if own else '',
        use=_USE_TRANSPORTS if own else ''), encoding='utf-8')
    return {FASTDDS_PROFILES_ENV: str(path.resolve())}


@contextmanager
def environ(values: Mapping[str, str]) -> Iterator[None]:
    """``values`` in ``os.environ`` for the block (a participant made in it reads them), as they were after."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def apply_to_this_process(domain_id: int, discovery: str = 'local') -> None:
    """Set the rules in ``os.environ`` (before ``rclpy.init`` reads them; children inherit them)."""
    os.environ.update(ros_environ(domain_id, {}, discovery))
    if discovery == 'local':
        os.environ.pop('ROS_STATIC_PEERS', None)
