"""Repair bags whose MCAP file was cut short (recorder killed, disk full).

:func:`recover_bag` rewrites each truncated file as a complete MCAP file (same profile, schemas, channels
with their QoS, metadata records and every message that reads back, then summary, indexes and footer)
and (re)writes ``metadata.yaml``. No step can lose data: the repaired file is written to
``<name>.mcap.recovering`` and fsynced, the original renamed to ``<name>.mcap.orig`` (``.orig.1``, ...
if taken; with ``keep_original=False`` replaced, still atomically), then the repaired file renamed to
``<name>.mcap``. It also gets a metadata record ``delay_control.recovery`` saying what was recovered.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ..errors import RecoverError
from .files import open_files
from .metadata import (
    CONFIG_KEY,
    RECOVERY_RECORD,
    ROS_DISTRO,
    ROSBAG2_RECORD,
    FileEntry,
    build_metadata,
    record_distro,
    rosbag2_record,
    write_metadata_file,
)
from .raw_bag import RawBag
from .writer import LIBRARY, config_json

if TYPE_CHECKING:
    from .mcap_file import McapFile


@dataclass
class FileRecovery:
    """What happened to one file of the bag.

    Attributes:
        path: The (now complete) MCAP file.
        original: Where the original was kept (``None`` if not kept or not rewritten).
        rewritten: Whether the file was rewritten (it was truncated, or ``force``).
        messages: Messages in the file now.
        bytes_valid: Bytes of the original that read back.
        file_size: Size of the original.
        last_log_time_ns: Latest log time recovered.
        reason: Why reading of the original stopped.
    """

    path: Path
    original: Path | None
    rewritten: bool
    messages: int
    bytes_valid: int
    file_size: int
    last_log_time_ns: int | None
    reason: str


@dataclass
class RecoverReport:
    """Result of :func:`recover_bag`."""

    path: Path
    files: list[FileRecovery] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)
    metadata_path: Path | None = None

    @property
    def messages(self) -> int:
        """Messages in the recovered bag."""
        return sum(f.messages for f in self.files)

    @property
    def rewritten(self) -> bool:
        """Whether any file had to be rewritten."""
        return any(f.rewritten for f in self.files)

    def __str__(self) -> str:
        """Human-readable account."""
        lines = [f'bag {self.path}: {self.messages} messages in {len(self.files)} file(s)']
        for f in self.files:
            if f.rewritten:
                kept = f', original kept as {f.original.name}' if f.original else ''
                lines.append(
                    f'  {f.path.name}: rewritten with {f.messages} messages '
                    f'({f.bytes_valid} of {f.file_size} bytes read back; {f.reason or "complete"}){kept}'
                )
            else:
                lines.append(f'  {f.path.name}: complete, left as is ({f.messages} messages)')
        lines += [f'  {name}: {count}' for name, count in sorted(self.topics.items())]
        if self.metadata_path:
            lines.append(f'  wrote {self.metadata_path}')
        return '\n'.join(lines)


def _free(path: Path) -> Path:
    if not path.exists():
        return path
    i = 1
    while path.with_name(f'{path.name}.{i}').exists():
        i += 1
    return path.with_name(f'{path.name}.{i}')


def _readable_counts(mf: McapFile) -> dict[int, int]:
    # Messages whose channel record was lost cannot be rewritten meaningfully.
    return {c: n for c, n in mf.counts.items() if c in mf.channels}


def metadata_from_bag(bag: RawBag, ros_distro: str | None = None) -> dict[str, Any]:
    """Build the ``metadata.yaml`` mapping from a bag's contents."""
    files = []
    for mf in bag.files:
        count = sum(_readable_counts(mf).values())
        start, duration = (mf.start_ns, mf.end_ns - mf.start_ns) if count else (0, 0)
        files.append(FileEntry(mf.path.name, start, duration, count))
    topics = list(bag.topics.values())
    config = bag.config
    custom = dict((bag.metadata_yaml or {}).get('custom_data') or {})
    if config is not None:
        custom[CONFIG_KEY] = config if isinstance(config, str) else config_json(config)
    distro = ros_distro or (bag.metadata_yaml or {}).get('ros_distro')
    if not distro:
        distro = next((d for r in bag.metadata_records(ROSBAG2_RECORD) if (d := record_distro(r))), ROS_DISTRO)
    return build_metadata(topics=topics, files=files, custom_data=custom, ros_distro=str(distro))


def _rewrite(mf: McapFile, target: Path, info: dict[str, Any]) -> int:
    compression = (
        CompressionType.ZSTD if 'zstd' in mf.compressions or not mf.compressions
        else CompressionType.LZ4 if 'lz4' in mf.compressions
        else CompressionType.NONE
    )
    report = mf.report
    written = 0
    with target.open('wb') as out:
        writer = McapWriter(out, compression=compression)
        writer.start(profile=mf.profile or 'ros2', library=mf.library or LIBRARY)
        schemas = {
            sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(mf.schemas.items())
        }
        channels = {
            cid: writer.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0), dict(c.metadata))
            for cid, c in sorted(mf.channels.items())
        }
        for name, data in mf.metadata:
            if name != ROSBAG2_RECORD:  # rewritten below with the new counts
                writer.add_metadata(name, data)
        for batch in mf.all_messages():
            for i, cid in enumerate(batch.channel.tolist()):
                new = channels.get(cid)
                if new is None:
                    continue
                writer.add_message(
                    channel_id=new,
                    log_time=int(batch.log_time[i]),
                    data=batch.payload(i),
                    publish_time=int(batch.publish_time[i]),
                    sequence=int(batch.sequence[i]),
                )
                written += 1
        assert report is not None
        writer.add_metadata(
            RECOVERY_RECORD,
            {
                'recovered_at': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
                'original_size': str(report.file_size),
                'bytes_valid': str(report.bytes_valid),
                'messages': str(written),
                'last_log_time_ns': str(report.last_log_time_ns if report.last_log_time_ns is not None else ''),
                'reason': report.reason,
            },
        )
        writer.add_metadata(ROSBAG2_RECORD, rosbag2_record(info))
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    return written


def recover_bag(
    path: str | os.PathLike[str],
    *,
    keep_original: bool = True,
    force: bool = False,
    write_metadata: bool | None = None,
) -> RecoverReport:
    """Rewrite the truncated MCAP files of a bag as complete files; rebuild ``metadata.yaml``.

    Args:
        path: Bag directory (or one ``.mcap`` file).
        keep_original: Keep each original as ``<name>.mcap.orig``.
        force: Rewrite files that are complete too.
        write_metadata: Write ``metadata.yaml``; default yes for a directory, no for a file.

    Returns:
        What was recovered (``str(report)`` reads well).

    Raises:
        NotABagError: Not a bag.
        RecoverError: A file holds nothing readable (not even its channels).
    """
    bag = RawBag(*open_files(path))
    root, files = bag.path, bag.files
    info = metadata_from_bag(bag)
    report = RecoverReport(root)
    for mf in files:
        scan = mf.report
        assert scan is not None
        count = sum(_readable_counts(mf).values())
        if not scan.truncated and not force:
            report.files.append(
                FileRecovery(mf.path, None, False, count, scan.bytes_valid, scan.file_size, scan.last_log_time_ns, '')
            )
            continue
        if not mf.channels and not mf.schemas:
            msg = f'nothing to recover in {mf.path}: {scan.reason or "no channels"} ({scan.bytes_valid} bytes readable)'
            raise RecoverError(msg)
        tmp = mf.path.with_name(mf.path.name + '.recovering')
        try:
            written = _rewrite(mf, tmp, info)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        original = None
        if keep_original:
            original = _free(mf.path.with_name(mf.path.name + '.orig'))
            os.replace(mf.path, original)
        os.replace(tmp, mf.path)
        report.files.append(
            FileRecovery(
                mf.path, original, True, written, scan.bytes_valid, scan.file_size, scan.last_log_time_ns, scan.reason
            )
        )
    report.topics = {name: t.message_count for name, t in bag.topics.items()}
    if write_metadata if write_metadata is not None else root.is_dir():
        report.metadata_path = write_metadata_file(root, info)
    return report


