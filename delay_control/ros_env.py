"""The environment every ROS process we start runs in (no rclpy import).

``local`` discovery (tests, CI, the default): ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, no static peers, and
a ``ROS_DOMAIN_ID`` of its own per run (:func:`claim_domain`, by ``flock``).  ``user`` discovery, for a drive
on another computer, keeps the user's settings (:func:`user_domain` checks them).  Details: ``doc/tools.md``.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO

from delay_control.core.errors import DelayControlError

#: Usable ROS domain IDs on Linux (ports stay below 32768 for 0-101).
DOMAIN_RANGE = range(1, 102)
#: How a run finds its peers (see the module doc).
DISCOVERY = ('local', 'user')
#: What rcl accepts in ROS_AUTOMATIC_DISCOVERY_RANGE (OFF is refused for a run: see the module doc).
RANGES = ('SUBNET', 'LOCALHOST', 'SYSTEM_DEFAULT')
#: ROS domain IDs rcl accepts on Linux (0-101 and 215-232 keep the ports valid).
USER_DOMAINS = (*range(0, 102), *range(215, 233))
_held: dict[int, IO[bytes]] = {}


class DomainError(DelayControlError):
    """No free ROS domain ID is left."""


def _lock_dir() -> Path:
    path = Path(os.environ.get('DELAY_CONTROL_LOCK_DIR', tempfile.gettempdir())) / 'delay_control-domains'
    path.mkdir(parents=True, exist_ok=True)
    return path


def claim_domain(preferred: int | None = None) -> int:
    """Claim a free domain ID for this process and return it (held until the process ends)."""
    order = list(DOMAIN_RANGE)
    if preferred is not None and preferred in DOMAIN_RANGE:
        order.remove(preferred)
        order.insert(0, preferred)
    else:
        # start at a pid-dependent place: fewer collisions to skip over
        start = os.getpid() % len(order)
        order = order[start:] + order[:start]
    for dom in order:
        if dom in _held:
            continue
        f = open(_lock_dir() / f'{dom}.lock', 'wb')  # noqa: SIM115 - held open on purpose
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held[dom] = f
        return dom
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


def apply_to_this_process(domain_id: int, discovery: str = 'local') -> None:
    """Set the rules in ``os.environ`` (before ``rclpy.init`` reads them; children inherit them)."""
    os.environ.update(ros_environ(domain_id, {}, discovery))
    if discovery == 'local':
        os.environ.pop('ROS_STATIC_PEERS', None)
