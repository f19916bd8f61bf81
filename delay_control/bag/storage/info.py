"""Bag summaries: a dict for programs, a text block for humans (like ``ros2 bag info``)."""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone
from typing import Any

from .files import open_files
from .metadata import ROSBAG2_RECORD, record_distro
from .raw_bag import RawBag


def bag_info(bag: RawBag | str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise a bag.

    Args:
        bag: An opened bag (:class:`~delay_control.bag.reader.Bag` or its base :class:`RawBag`) or a path.

    Returns:
        Keys: ``path``, ``files`` (name, size, library, truncated...), ``storage``,
        ``ros_distro``, ``topics`` (name, type, count, qos, type_hash), ``message_count``,
        ``start_ns``, ``end_ns``, ``duration_s``, ``compression`` (chunk compressions),
        ``config`` (stored experiment configuration or ``None``), ``truncated``,
        ``recovered`` (dict of what :func:`recover_bag` noted, or ``None``) and
        ``reports`` (per-file read accounts).
    """
    if not isinstance(bag, RawBag):
        bag = RawBag(*open_files(bag))
    meta = bag.metadata_yaml or {}
    distros = [d for rec in bag.metadata_records(ROSBAG2_RECORD) if (d := record_distro(rec))]
    compressions = sorted({c or 'none' for mf in bag.files for c in mf.compressions})
    return {
        'path': str(bag.path),
        'files': [
            {
                'path': mf.path.name,
                'size': mf.size,
                'profile': mf.profile,
                'library': mf.library,
                'message_count': mf.message_count,
                'truncated': bool(mf.report and mf.report.truncated),
            }
            for mf in bag.files
        ],
        'storage': 'mcap',
        'ros_distro': meta.get('ros_distro') or (distros[0] if distros else ''),
        'has_metadata_yaml': bag.metadata_yaml is not None,
        'topics': [
            {
                'name': t.name,
                'type': t.msgtype,
                'count': t.message_count,
                'serialization_format': t.encoding,
                'qos': [q.to_dict() for q in t.qos],
                'type_hash': t.type_hash,
            }
            for t in sorted(bag.topics.values(), key=lambda t: t.name)
        ],
        'message_count': bag.message_count,
        'start_ns': bag.start_ns,
        'end_ns': bag.end_ns,
        'duration_s': bag.duration_ns / 1e9,
        'compression': compressions,
        'config': bag.config,
        'truncated': bag.truncated,
        'recovered': bag.recovery,
        'reports': [r.as_dict() for r in bag.reports],
    }


def _time(ns: int) -> str:
    stamp = datetime.fromtimestamp(ns / 1e9, tz=timezone.utc)
    return f'{stamp:%Y-%m-%d %H:%M:%S}.{ns % 10**9 // 10**6:03d} UTC ({ns // 10**9}.{ns % 10**9:09d})'


def _size(nbytes: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if nbytes < 1024 or unit == 'GiB':
            return f'{nbytes:.1f} {unit}' if unit != 'B' else f'{int(nbytes)} B'
        nbytes /= 1024
    return f'{nbytes:.1f} GiB'


def format_info(info: dict[str, Any]) -> str:
    """Render :func:`bag_info` output as text, in the spirit of ``ros2 bag info``."""
    files = info['files']
    lines = [
        f'Files:             {", ".join(f["path"] for f in files)}',
        f'Bag size:          {_size(sum(f["size"] for f in files))}',
        f'Storage id:        {info["storage"]}',
        f'ROS Distro:        {info["ros_distro"] or "unknown"}',
        f'Duration:          {info["duration_s"]:.3f}s',
    ]
    if info['message_count']:
        lines += [f'Start:             {_time(info["start_ns"])}', f'End:               {_time(info["end_ns"])}']
    lines += [
        f'Messages:          {info["message_count"]}',
        f'Chunk compression: {", ".join(info["compression"]) or "none"}',
    ]
    topics = info['topics']
    width = max((len(t['name']) for t in topics), default=0)
    twidth = max((len(t['type']) for t in topics), default=0)
    for i, t in enumerate(topics):
        label = 'Topic information: ' if i == 0 else ' ' * 19
        lines.append(
            f'{label}Topic: {t["name"]:<{width}} | Type: {t["type"]:<{twidth}} | '
            f'Count: {t["count"]} | Serialization Format: {t["serialization_format"]}'
        )
    if not topics:
        lines.append('Topic information: (none)')
    if info['truncated']:
        for rep, f in zip(info['reports'], files):
            if rep['truncated']:
                last = _time(rep['last_log_time_ns']) if rep['last_log_time_ns'] is not None else 'none'
                share = 100 * rep['bytes_valid'] / max(rep['file_size'], 1)
                lines.append(
                    f'TRUNCATED:         {f["path"]}: {rep["messages"]} messages read back, '
                    f'{rep["bytes_valid"]} of {rep["file_size"]} bytes ({share:.1f} %), '
                    f'last good time {last}; {rep["reason"]}'
                )
        lines.append('                   (recover_bag() rewrites it as a complete file)')
    else:
        lines.append('Status:            complete')
    if info['recovered']:
        rec = info['recovered']
        lines.append(f'Recovered:         yes ({", ".join(f"{k}={v}" for k, v in sorted(rec.items()))})')
    if info['config'] is not None:
        lines.append(f'Config:            {json.dumps(info["config"], sort_keys=True)}')
    return '\n'.join(lines)
