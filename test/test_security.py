"""``run --security KEYSTORE``: the enclaves a run needs and the environment its processes get (no DDS here)."""

from __future__ import annotations

from pathlib import Path

import pytest

from delay_control.core.errors import ConfigError
from delay_control.run import security
from delay_control.run.plan import make_plan


def _keystore(root: Path, processes: list[str]) -> Path:
    for p in processes:
        where = root / 'enclaves' / 'delay_control' / p
        where.mkdir(parents=True)
        for f in security.ENCLAVE_FILES:
            (where / f).write_text('test')
    return root


def test_a_keystore_without_the_run_s_enclaves_is_refused_naming_them_and_how_to_make_them(tmp_path) -> None:
    with pytest.raises(ConfigError) as err:
        make_plan(duration=1.0, out=tmp_path / 'out', processes='control', security=tmp_path / 'none')
    assert 'ros2 security create_keystore' in str(err.value)
    keystore = _keystore(tmp_path / 'ks', ['recorder', 'plant_sim'])
    with pytest.raises(ConfigError) as err:
        make_plan(duration=1.0, out=tmp_path / 'out', processes='control', security=keystore)
    text = str(err.value)
    assert '/delay_control/control (no cert.pem' in text and '/delay_control/run (no' in text
    assert f'ros2 security create_enclave {keystore} /delay_control/control' in text
    assert '/delay_control/plant_sim' not in text.split('Make them')[0]


def test_a_complete_keystore_gives_every_process_its_enclave_and_enforces_security(tmp_path) -> None:
    keystore = _keystore(tmp_path / 'ks', ['recorder', 'loop', 'run'])
    plan = make_plan(duration=1.0, out=tmp_path / 'out', security=keystore)
    assert plan.security == keystore and plan.flags['security'] == str(keystore)
    assert security.enclaves(['recorder', 'loop']) == {'recorder': '/delay_control/recorder',
                                                       'loop': '/delay_control/loop', 'run': '/delay_control/run'}
    env = security.environ(keystore)
    assert env == {'ROS_SECURITY_KEYSTORE': str(keystore.resolve()), 'ROS_SECURITY_ENABLE': 'true',
                   'ROS_SECURITY_STRATEGY': 'Enforce'}
    assert security.ros_args('loop') == ['--enclave', '/delay_control/loop']
