"""SROS2 for a run (``run --security KEYSTORE``): one enclave per process, DDS security enforced.

Pure (no rclpy).  With a keystore made by ``ros2 security`` (sros2) every process of the run starts
with ``ROS_SECURITY_KEYSTORE``, ``ROS_SECURITY_ENABLE=true``, ``ROS_SECURITY_STRATEGY=Enforce`` and
``--ros-args --enclave /delay_control/<process>``: a participant without a valid identity and
permissions of that keystore cannot join the run's topics, which is what keeps a foreign publisher
out at the transport.  It needs a Fast DDS built with its security plugins; the wheels this project
installs have none (README: "Who may command the arm"), so here it is checked, not run.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from delay_control.core.errors import ConfigError

#: Every enclave of a run sits under this one.
ROOT = '/delay_control'
#: The files ``ros2 security create_enclave`` writes into each enclave's directory.
ENCLAVE_FILES = ('cert.pem', 'key.pem', 'governance.p7s', 'permissions.p7s', 'identity_ca.cert.pem',
                 'permissions_ca.cert.pem')
#: The orchestrator's own node (it calls the nodes' services and reads the graph).
ORCHESTRATOR = 'run'


def enclave(process: str) -> str:
    """The enclave of one process of the run."""
    return f'{ROOT}/{process}'


def enclaves(processes: Iterable[str]) -> dict[str, str]:
    """``{process: enclave}`` for the run's processes and the orchestrator."""
    return {p: enclave(p) for p in (*processes, ORCHESTRATOR)}


def check_keystore(keystore: Path, wanted: dict[str, str]) -> None:
    """Refuse a keystore that lacks an enclave or a file of one, saying how to make them.

    Raises:
        ConfigError: Names each missing enclave (or file) and the ``ros2 security`` commands that make them.
    """
    if not keystore.is_dir():
        raise ConfigError(f'--security: {keystore} is not a directory; make the keystore with: '
                          f'ros2 security create_keystore {keystore}')
    missing = []
    for name in wanted.values():
        where = keystore / 'enclaves' / name.lstrip('/')
        lacking = [f for f in ENCLAVE_FILES if not (where / f).is_file()]
        if lacking:
            missing.append((name, lacking))
    if missing:
        lines = [f'{name} (no {", ".join(files)})' for name, files in missing]
        make = '; '.join(f'ros2 security create_enclave {keystore} {name}' for name, _ in missing)
        raise ConfigError(f'--security: keystore {keystore} lacks enclaves: {"; ".join(lines)}. Make them with: '
                          f'{make}')


def environ(keystore: Path) -> dict[str, str]:
    """The environment every process of a secured run gets."""
    return {'ROS_SECURITY_KEYSTORE': str(keystore.resolve()), 'ROS_SECURITY_ENABLE': 'true',
            'ROS_SECURITY_STRATEGY': 'Enforce'}


def ros_args(process: str) -> list[str]:
    """What goes after ``--ros-args`` for ``process``."""
    return ['--enclave', enclave(process)]
