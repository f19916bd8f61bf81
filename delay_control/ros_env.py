"""The environment every ROS process we start runs in (no rclpy import).

Two rules hold for every process this project, its tests or CI start:

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so Fast DDS never sends discovery
  traffic off the machine;
* a ``ROS_DOMAIN_ID`` of its own per run, so parallel runs do not see each other.
  :func:`claim_domain` hands out one that no other live process of ours holds,
  by taking an exclusive ``flock`` on a per-domain lock file; the lock goes with
  the process (no stale claims after a crash).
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


def release_domain(dom: int) -> None:
    """Give a claimed domain back."""
    f = _held.pop(dom, None)
    if f is not None:
        f.close()


def ros_environ(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """Return an environment for a child ROS process on ``domain_id``, discovery on localhost."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_STATIC_PEERS', None)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


def apply_to_this_process(domain_id: int) -> None:
    """Set the rules in ``os.environ`` (before ``rclpy.init`` reads them)."""
    os.environ.update(ros_environ(domain_id, {}))
