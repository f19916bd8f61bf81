"""rosbag2-compatible MCAP bags without ROS: write, read (also cut-short files), repair.

Nothing here imports rclpy, so bags can be analysed on any laptop with numpy,
``mcap`` and ``rosbags``.

* :class:`BagWriter` writes what ``ros2 bag record -s mcap`` (Jazzy) writes,
  crash-safe (at most ``flush_interval`` seconds lost on SIGKILL).
* :func:`open_bag` reads bag directories or ``.mcap`` files, complete or
  truncated, and decodes JointState / Float64MultiArray / JointTrajectory
  topics to numpy arrays without one Python object per message.
* :func:`recover_bag` rewrites a cut-short bag into a complete one.
* :func:`bag_info` / :func:`format_info` summarise a bag.
"""

from __future__ import annotations

import importlib.util


def _require_extras() -> None:
    # mcap, rosbags and zstandard are the 'bag' extra of setup.py, not core requirements.
    missing = [name for name in ('mcap', 'rosbags', 'zstandard') if importlib.util.find_spec(name) is None]
    if missing:
        msg = (
            f'delay_control.bag needs {", ".join(missing)}; install the bag extra, '
            "e.g. pip install 'delay_control[bag]' (or pip install mcap rosbags zstandard)"
        )
        raise ModuleNotFoundError(msg, name=missing[0])


_require_extras()

from .results import (  # noqa: E402
    DiagnosticsSample,
    DiagnosticStatusRecord,
    JointStateArrays,
    JointTrajectoryArrays,
    MultiArrayArrays,
)
from .errors import (  # noqa: E402
    BagError,
    BagWriteError,
    CorruptBagError,
    DecodeError,
    EmptyBagError,
    NotABagError,
    RecoverError,
    TopicNotFoundError,
    UnknownTypeError,
    UnsupportedBagError,
)
from .info import bag_info, format_info  # noqa: E402
from .mcapio import ScanReport  # noqa: E402
from .qos import Qos  # noqa: E402
from .raw import RawMessages  # noqa: E402
from .reader import Bag, TopicInfo, open_bag  # noqa: E402
from .recover import RecoverReport, recover_bag  # noqa: E402
from .schemas import deserialize, jazzy_typestore, message_definition, new_message, serialize, type_hash  # noqa: E402
from .writer import BagWriter  # noqa: E402

__all__ = [
    'Bag',
    'BagError',
    'BagWriteError',
    'BagWriter',
    'CorruptBagError',
    'DecodeError',
    'DiagnosticStatusRecord',
    'DiagnosticsSample',
    'EmptyBagError',
    'JointStateArrays',
    'JointTrajectoryArrays',
    'MultiArrayArrays',
    'NotABagError',
    'Qos',
    'RawMessages',
    'RecoverError',
    'RecoverReport',
    'ScanReport',
    'TopicInfo',
    'TopicNotFoundError',
    'UnknownTypeError',
    'UnsupportedBagError',
    'bag_info',
    'deserialize',
    'format_info',
    'jazzy_typestore',
    'message_definition',
    'new_message',
    'open_bag',
    'recover_bag',
    'serialize',
    'type_hash',
]
