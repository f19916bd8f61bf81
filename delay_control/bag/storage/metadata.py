"""rosbag2 ``metadata.yaml`` (version 9, as ROS 2 Jazzy writes it) and the ``rosbag2`` MCAP metadata record.

rosbag2 writes ``metadata.yaml`` only when a recording closes; a killed recorder leaves none, which
:func:`delay_control.bag.storage.recover.recover_bag` rebuilds from the MCAP contents. The MCAP file ends
with a metadata record ``rosbag2`` as rosbag2_storage_mcap writes it (``MCAPStorage::update_metadata``):
key ``ROS_DISTRO``; and, as later rosbag2 releases add, ``serialized_metadata`` (the same mapping without
the top-level key), from which a reader restores ``custom_data`` of a bag whose ``metadata.yaml`` was lost.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import yaml

from ..errors import NotABagError, UnsupportedBagError
from .qos import YAML_LOADER, Qos, qos_from_yaml

if TYPE_CHECKING:
    from collections.abc import Sequence
    from pathlib import Path

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
CONFIG_KEY = 'delay_control.config'
ROSBAG2_RECORD = 'rosbag2'  # MCAP metadata record of rosbag2_storage_mcap
DISTRO_KEY = 'ROS_DISTRO'  # its key for the distribution (older files of this package wrote 'ros_distro')
CONFIG_RECORD = 'delay_control'  # MCAP metadata record holding CONFIG_KEY, written first
RECOVERY_RECORD = 'delay_control.recovery'  # MCAP metadata record written by recover_bag
#: MCAP metadata record of the further custom_data a writer was given (``BagWriter.custom``), written at close.
CUSTOM_RECORD = 'delay_control.custom'


@dataclass
class TopicEntry:
    """One topic as listed in ``topics_with_message_count``."""

    name: str
    msgtype: str
    message_count: int = 0
    qos: list[Qos] = field(default_factory=list)
    type_hash: str = ''
    encoding: str = 'cdr'  # serialization_format in the file


@dataclass
class FileEntry:
    """One storage file as listed under ``files``."""

    path: str
    start_ns: int
    duration_ns: int
    message_count: int


def build_metadata(
    *,
    topics: Sequence[TopicEntry],
    files: Sequence[FileEntry],
    custom_data: dict[str, str] | None = None,
    ros_distro: str = ROS_DISTRO,
) -> dict[str, Any]:
    """Return the ``rosbag2_bagfile_information`` mapping for an MCAP bag.

    Start and duration of the bag span all files; an empty bag has both 0. Layout
    (``rosbag2_storage/yaml.hpp`` of Jazzy)::

        version: 9
        storage_identifier: mcap
        duration: {nanoseconds: ...}
        starting_time: {nanoseconds_since_epoch: ...}
        message_count: ...
        topics_with_message_count:
          - topic_metadata: {name, type, serialization_format,
                             offered_qos_profiles: [...], type_description_hash}
            message_count: ...
        compression_format: ''      # '' and '': MCAP compresses its chunks itself
        compression_mode: ''
        relative_file_paths: [<dir>_0.mcap]
        files: [{path, starting_time, duration, message_count}]
        custom_data: {delay_control.config: '<JSON>'}
        ros_distro: jazzy
    """
    nonempty = [f for f in files if f.message_count]
    start = min((f.start_ns for f in nonempty), default=0)
    end = max((f.start_ns + f.duration_ns for f in nonempty), default=0)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(end - start)},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(sum(f.message_count for f in files)),
        'topics_with_message_count': [
            {
                'topic_metadata': {
                    'name': t.name,
                    'type': t.msgtype,
                    'serialization_format': t.encoding,
                    'offered_qos_profiles': [q.to_dict() for q in t.qos],
                    'type_description_hash': t.type_hash,
                },
                'message_count': int(t.message_count),
            }
            for t in topics
        ],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [
            {
                'path': f.path,
                'starting_time': {'nanoseconds_since_epoch': int(f.start_ns)},
                'duration': {'nanoseconds': int(f.duration_ns)},
                'message_count': int(f.message_count),
            }
            for f in files
        ],
        'custom_data': dict(custom_data or {}),
        'ros_distro': ros_distro,
    }


def dump_serialized(info: dict[str, Any]) -> str:
    """YAML of the inner mapping, for the MCAP ``rosbag2`` metadata record."""
    return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)


def rosbag2_record(info: dict[str, Any]) -> dict[str, str]:
    """The ``rosbag2`` MCAP metadata record of a bag whose ``metadata.yaml`` mapping is ``info``."""
    return {'serialized_metadata': dump_serialized(info), DISTRO_KEY: str(info.get('ros_distro', ROS_DISTRO))}


def record_distro(record: dict[str, str]) -> str:
    """The distribution a ``rosbag2`` record names (``''`` if none)."""
    return record.get(DISTRO_KEY) or record.get('ros_distro') or ''


def write_metadata_file(bag_dir: Path, info: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename)."""
    path = bag_dir / METADATA_FILE
    tmp = path.with_suffix('.yaml.tmp')
    text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False, default_flow_style=False)
    with tmp.open('w', encoding='utf-8') as out:
        out.write(text)
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, path)
    return path


def read_metadata_file(bag_dir: Path) -> dict[str, Any] | None:
    """Return the inner mapping of ``bag_dir/metadata.yaml``, or ``None`` if absent.

    Raises:
        NotABagError: The file is not rosbag2 metadata.
        UnsupportedBagError: Storage other than MCAP, file-level compression or a newer version.
    """
    path = bag_dir / METADATA_FILE
    if not path.is_file():
        return None
    try:
        info = (yaml.load(path.read_text(encoding='utf-8'), Loader=YAML_LOADER) or {})['rosbag2_bagfile_information']
    except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as exc:
        msg = f'{path} is not rosbag2 metadata (no rosbag2_bagfile_information mapping): {exc}'
        raise NotABagError(msg) from None
    storage = info.get('storage_identifier', '')
    if storage != 'mcap':
        msg = f'{bag_dir} uses storage {storage!r}; only mcap is supported (try `ros2 bag convert`)'
        raise UnsupportedBagError(msg)
    if info.get('compression_mode') and str(info['compression_mode']).lower() not in {'', 'none'}:
        msg = (
            f'{bag_dir} uses rosbag2 {info["compression_mode"]!r} compression '
            f'({info.get("compression_format")!r}); decompress it first'
        )
        raise UnsupportedBagError(msg)
    if int(info.get('version', 0)) > METADATA_VERSION:
        msg = f'{path} has rosbag2 metadata version {info["version"]}; this reader knows up to 9'
        raise UnsupportedBagError(msg)
    return info


def topics_from_metadata(info: dict[str, Any]) -> list[TopicEntry]:
    """Parse ``topics_with_message_count`` into :class:`TopicEntry` objects."""
    out: list[TopicEntry] = []
    for item in info.get('topics_with_message_count') or []:
        meta = item.get('topic_metadata') or {}
        out.append(
            TopicEntry(
                name=str(meta.get('name', '')),
                msgtype=str(meta.get('type', '')),
                message_count=int(item.get('message_count', 0)),
                qos=qos_from_yaml(meta.get('offered_qos_profiles')),
                type_hash=str(meta.get('type_description_hash', '')),
                encoding=str(meta.get('serialization_format', 'cdr')),
            )
        )
    return out
