"""Build script for delay_control (ament_python).

Two ways to install, both supported:

* colcon (a ROS 2 user): ``setup.py install|develop``; ``setup.cfg`` sends the
  console scripts to ``<prefix>/lib/delay_control``, where ``ros2 run`` looks.
* pip into a virtual environment: a wheel always puts console scripts in
  ``bin/``.  So that ``ros2 run``-style look-ups (``<prefix>/lib/<pkg>/<exe>``)
  also work there, wheel builds add small launchers to ``lib/delay_control``.
  They are only added for wheel builds, so colcon installs never see two files
  for one path.

Both build the core's C kernels (``delay_control/core/_kernels.c``) and the delay
relay's release thread (``delay_control/nodes/_release.c``) when a C compiler is at
hand.  Both are optional: without a compiler the install still succeeds, the core
runs the same loops with numba or as plain Python, and the release is a Python
thread.  They use no Python API (ctypes loads them), so Python headers are not
needed; the release needs no ROS headers either.  The kernels'
constants (the packed rows, the law codes) come from a header that ``build_ext``
generates from ``delay_control/core/laws.py``, ``replay.py`` and ``delay_estimator.py``, where they
are declared.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from glob import glob

from setuptools import Extension, find_packages, setup
from setuptools.command.build_ext import build_ext

PACKAGE = 'delay_control'
NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator')
#: What ``ros2 run delay_control <exe>`` starts: each node alone, and ``loop``, the nodes composed in
#: one process (``--without plant_sim`` for the control side beside a drive).
EXECUTABLES = {**{node: f'{PACKAGE}.nodes.{node}' for node in NODES}, 'loop': f'{PACKAGE}.nodes.compose'}

LAUNCHER = """#!/bin/sh
# ros2-run launcher for a pip install: prefer the interpreter of this prefix.
here=$(dirname "$0")
py="$here/../../bin/python3"
[ -x "$py" ] || py=python3
exec "$py" -m {module} "$@"
"""


def wheel_launchers() -> list[str]:
    """Write one launcher per executable under build/ and return their paths."""
    wheel_cmds = {'bdist_wheel', 'editable_wheel'}
    if not wheel_cmds.intersection(sys.argv):
        return []
    out = os.path.join('build', 'ros2run')
    os.makedirs(out, exist_ok=True)
    paths = []
    for exe, module in EXECUTABLES.items():
        path = os.path.join(out, exe)
        with open(path, 'w', encoding='utf-8') as f:
            f.write(LAUNCHER.format(module=module))
        os.chmod(path, 0o755)
        paths.append(path)
    return paths


data_files = [
    ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
    (f'share/{PACKAGE}', ['package.xml']),
    (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml'))),
    (f'share/{PACKAGE}/layouts', sorted(glob('layouts/*.json') + glob('layouts/*.xml'))),
]
launchers = wheel_launchers()
if launchers:
    data_files.append((f'lib/{PACKAGE}', launchers))

# IEEE semantics, so that C, numba and Python agree: no fast-math, no FMA contraction.
kernels = Extension(
    f'{PACKAGE}.core._kernels',
    sources=[f'{PACKAGE}/core/_kernels.c'],
    # the generated header's sources
    depends=[f'{PACKAGE}/core/{name}.py' for name in ('laws', 'replay', 'delay_estimator', 'layout_header')],
    extra_compile_args=['-O2', '-std=c99', '-ffp-contract=off', '-fno-fast-math'],
    libraries=['m'],
    optional=True,
)
# The wall-clock delay relay's release thread, which publishes without Python's GIL (delay_control/nodes/release.py).
# Optional in the same way: without it the release is a Python thread.  No ROS headers: rclpy hands it rcl's function.
release = Extension(
    f'{PACKAGE}.nodes._release',
    sources=[f'{PACKAGE}/nodes/_release.c'],
    extra_compile_args=['-O2', '-std=c99', '-pthread'],
    extra_link_args=['-pthread'],
    optional=True,
)



class BuildKernels(build_ext):
    """``build_ext`` that first writes the kernels' generated header (``core/layout_header.py``)."""

    def run(self) -> None:
        """Generate the header into the build tree, put it on the include path, build."""
        here = os.path.dirname(os.path.abspath(__file__))
        spec = importlib.util.spec_from_file_location(
            'dc_layout_header', os.path.join(here, PACKAGE, 'core', 'layout_header.py'))
        gen = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(gen)  # standard library only: numpy is not there at build time
        include = os.path.join(self.build_temp, 'dc_include')
        gen.write(include)
        for ext in self.extensions:
            ext.include_dirs.append(include)
        super().run()


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    package_data={PACKAGE: ['data/*.json']},
    ext_modules=[kernels, release],
    cmdclass={'build_ext': BuildKernels},
    data_files=data_files,
    python_requires='>=3.10',
    # Only what apt provides too (python3-numpy, python3-yaml): colcon's
    # easy-install scripts check install_requires at start, so a requirement a
    # ROS user lacks would stop `ros2 run`.  The ROS wheels, bag I/O, numba and
    # matplotlib are extras (so are dask and pyarrow, 'study'); code that needs one says so when it is missing.
    install_requires=['numpy>=1.24', 'PyYAML>=6'],
    extras_require={
        'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
        'bag': ['mcap>=1.1', 'rosbags>=0.10', 'zstandard'],
        'fast': ['numba>=0.58'],
        'plots': ['matplotlib>=3.6'],
        # delay-control study (and sweep/tune beyond one chunk): the engine and the results' format
        'study': ['dask[distributed]>=2024.1', 'pyarrow>=14'],
        'test': [
            'pytest>=7',
            'pytest-timeout',
            'ruff>=0.6',
            'mcap-ros2-support>=0.5',
            'colcon-core',
            'colcon-ros',
            'colcon-python-setup-py',
            'colcon-bash',
        ],
    },
    zip_safe=False,
    maintainer='delay_control maintainers',
    maintainer_email='delay_control@example.com',
    description='Predictor-based input-delay compensation (Sharma et al. 2011) for ROS 2.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            *(f'{exe} = {module}:main' for exe, module in EXECUTABLES.items()),
            f'delay-control = {PACKAGE}.cli:main',
        ],
    },
)
