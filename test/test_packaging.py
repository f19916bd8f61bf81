"""The package installs the way both a pip user and a colcon user expect."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from delay_control.ros_env import ros_environ

TOP = Path(__file__).resolve().parent.parent
NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator')
#: What ros2 run starts: each node, and the composed loop.
EXECUTABLES = (*NODES, 'loop')
PREFIX = Path(sys.prefix)


def _installed_here() -> bool:
    return (PREFIX / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'delay_control').exists()


@pytest.fixture
def venv_install() -> Path:
    if not _installed_here():
        if os.environ.get('DELAY_CONTROL_DEV'):
            pytest.fail(f'scripts/dev should have installed delay_control into {PREFIX}')
        pytest.skip('delay_control is not installed into this interpreter (run the tests with bash scripts/dev test)')
    return PREFIX


def test_ament_index_finds_the_venv_install(venv_install: Path) -> None:
    code = 'from ament_index_python.packages import get_package_prefix; print(get_package_prefix("delay_control"))'
    env = {**os.environ, 'AMENT_PREFIX_PATH': str(venv_install)}
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, check=True, timeout=60)
    assert Path(out.stdout.strip()) == venv_install
    for node in EXECUTABLES:
        exe = venv_install / 'lib' / 'delay_control' / node
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        assert (venv_install / 'bin' / node).is_file()  # the console script too
    assert (venv_install / 'share' / 'delay_control' / 'package.xml').is_file()
    shipped = {p.name for p in (venv_install / 'share' / 'delay_control' / 'config').glob('*.yaml')}
    assert shipped == {p.name for p in (TOP / 'config').glob('*.yaml')} and 'default.yaml' in shipped
    layouts = {p.name for p in (venv_install / 'share' / 'delay_control' / 'layouts').iterdir()}
    assert layouts == {'delay_control.foxglove.json', 'delay_control.plotjuggler.xml'}
    # the C kernels were built and are the ones the installed package runs
    assert _backend(sys.executable, env, cwd=venv_install) == 'native'


def _backend(python: str, env: dict[str, str], cwd: Path, prelude: str = '') -> str:
    """Return the kernel backend a fresh interpreter picks when it imports the package from ``cwd``.

    The relay's release library (``nodes/_release.c``) must be installed beside it, built alike.
    """
    code = ('from delay_control.core import _native, backend; from delay_control.nodes import release; '
            'print(backend.BACKEND, _native.library_path(), release.library_path())')
    env = {k: v for k, v in env.items() if k != 'DELAY_CONTROL_KERNELS'}
    out = subprocess.run(['bash', '-c', f'{prelude}exec {python} -c "{code}"'], env=env, cwd=cwd,
                         capture_output=True, text=True, check=True, timeout=60)  # fmt: skip
    backend, path, release = out.stdout.split()
    for lib in (path, release):
        assert lib != 'None', f'not built: {out.stdout}'
        assert not Path(lib).is_relative_to(TOP / 'delay_control'), f'imported the checkout, not the install: {lib}'
    return backend


def _start_and_interrupt(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[int, str]:
    """Start a node, let it run, SIGINT it; return its exit code and output. Never leaves it running."""
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        time.sleep(3.0)
        assert proc.poll() is None, f'{cmd[0]} exited early: {proc.communicate()[0]}'
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        return proc.returncode, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_colcon_build_installs_like_a_ros_package(tmp_path: Path) -> None:
    colcon = shutil.which('colcon', path=str(PREFIX / 'bin')) or shutil.which('colcon')
    if colcon is None:
        pytest.fail('colcon is not installed '
                    '(it is in the test extra: colcon-core, colcon-ros, colcon-python-setup-py)')
    src = tmp_path / 'ws' / 'src' / 'delay_control'
    files = subprocess.run(['git', 'ls-files'], cwd=TOP, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(TOP / f, src / f)
    ws = tmp_path / 'ws'
    env = {k: v for k, v in os.environ.items() if k != 'AMENT_PREFIX_PATH'}
    build = subprocess.run([colcon, 'build', '--base-paths', 'src'], cwd=ws, env=env, capture_output=True, text=True,
                           timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    inst = ws / 'install' / 'delay_control'
    assert (inst / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'delay_control').is_file()
    assert (inst / 'share' / 'delay_control' / 'package.xml').is_file()
    assert (inst / 'share' / 'delay_control' / 'config' / 'default.yaml').is_file()
    for name in ('delay_control.foxglove.json', 'delay_control.plotjuggler.xml'):
        assert (inst / 'share' / 'delay_control' / 'layouts' / name).is_file(), name
    for node in EXECUTABLES:
        assert os.access(inst / 'lib' / 'delay_control' / node, os.X_OK), node
    # what `ros2 run delay_control plant_sim` does after `source install/setup.bash`
    exe = inst / 'lib' / 'delay_control' / 'plant_sim'
    run_env = ros_environ(int(os.environ['ROS_DOMAIN_ID']), env)
    code, out = _start_and_interrupt(
        ['bash', '-c', f'source {ws}/install/setup.bash && exec {exe} --ros-args -p rate_hz:=100.0'], run_env, tmp_path
    )
    assert code == 0, out
    assert 'Traceback' not in out, out
    assert _backend(sys.executable, env, cwd=tmp_path, prelude=f'source {ws}/install/setup.bash && ') == 'native'


def test_package_xml_names_every_ros_package_the_code_imports() -> None:
    """rosdep installs what package.xml lists: every ROS package imported anywhere must be there."""
    import ast
    import xml.etree.ElementTree as ET

    deps = {e.text for e in ET.parse(TOP / 'package.xml').getroot() if e.tag in ('exec_depend', 'depend')}
    ros = set()
    for path in (TOP / 'delay_control').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level else [])
            ros.update(n.split('.')[0] for n in names)
    ros &= {'rclpy', 'std_msgs', 'std_srvs', 'sensor_msgs', 'trajectory_msgs', 'rosgraph_msgs', 'diagnostic_msgs',
            'builtin_interfaces', 'rcl_interfaces', 'rosidl_runtime_py', 'ament_index_python', 'geometry_msgs',
            'lifecycle_msgs', 'action_msgs', 'controller_manager_msgs', 'rclpy_message_converter'}
    assert ros - deps == set()
    assert {'std_srvs', 'diagnostic_msgs', 'rosgraph_msgs', 'rosidl_runtime_py'} <= ros
