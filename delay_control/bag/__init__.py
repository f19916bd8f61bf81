"""rosbag2-compatible MCAP bags without ROS: write, read (also cut-short files), repair, summarise.

Nothing here imports rclpy, so bags can be analysed on any laptop with numpy, ``mcap`` and ``rosbags``
(the ``bag`` extra). Two sub-packages: :mod:`.storage` (MCAP record I/O: files, records, writing,
recovery, ``metadata.yaml`` and QoS) and :mod:`.messages` (CDR layouts, schemas and typestore,
decoders to numpy arrays); :mod:`.reader` joins them in :class:`Bag`. ``__all__`` lists the API.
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

# Every import below comes after the check (E402), so a missing extra is named, not a bare ImportError.
from .errors import (  # noqa: E402 -- after the extras check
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
from .messages.results import (  # noqa: E402 -- after the extras check
    DiagnosticsSample,
    DiagnosticStatusRecord,
    JointStateArrays,
    JointTrajectoryArrays,
    MultiArrayArrays,
)
from .messages.schemas import (  # noqa: E402 -- after the extras check
    deserialize,
    jazzy_typestore,
    message_definition,
    new_message,
    serialize,
    type_hash,
)
from .reader import Bag, open_bag  # noqa: E402 -- after the extras check
from .storage.info import bag_info, format_info  # noqa: E402 -- after the extras check
from .storage.mcap_file import ScanReport  # noqa: E402 -- after the extras check
from .storage.qos import Qos  # noqa: E402 -- after the extras check
from .storage.raw_bag import TopicInfo  # noqa: E402 -- after the extras check
from .storage.records import RawMessages  # noqa: E402 -- after the extras check
from .storage.recover import RecoverReport, recover_bag  # noqa: E402 -- after the extras check
from .storage.writer import BagWriter  # noqa: E402 -- after the extras check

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
