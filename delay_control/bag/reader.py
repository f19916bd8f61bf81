"""Open rosbag2 MCAP bags (complete or cut short) and decode topics to arrays.

Accepted inputs (:func:`open_bag`):

* a rosbag2 directory with ``metadata.yaml`` (its ``relative_file_paths`` name the files);
* a rosbag2 directory without it (a killed recorder): its ``*.mcap`` files, in split order;
* a single ``.mcap`` file.

Bags need not come from this package: anything with MCAP profile ``ros2``
and CDR messages works (``ros2 bag record -s mcap``, ``rosbags``).  The
contents of the MCAP files are the truth for topics, counts and times;
``metadata.yaml`` only adds the file list and ``custom_data``.

Messages are read chunk by chunk and only the requested topics are kept, so
memory grows with the data asked for, not with the bag.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .decoders import (
    decode_diagnostics,
    decode_joint_states,
    decode_joint_trajectory,
    decode_multi_array,
    decoder_for,
)
from .errors import DecodeError, EmptyBagError, NotABagError, TopicNotFoundError, UnsupportedBagError
from .mcapio import McapFile, ScanReport
from .metadata import CONFIG_KEY, CONFIG_RECORD, RECOVERY_RECORD, read_metadata_file, topics_from_metadata
from .qos import Qos, qos_from_yaml
from .raw import RawMessages
from .schemas import typestore_from_schemas

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence
    from types import TracebackType

    from rosbags.typesys.store import Typestore

    from .results import DiagnosticsSample, JointStateArrays, JointTrajectoryArrays, MultiArrayArrays

@dataclass
class TopicInfo:
    """One topic of a bag.

    Attributes:
        name: Topic name.
        msgtype: Message type, e.g. ``sensor_msgs/msg/JointState``.
        message_count: Messages readable from the bag.
        qos: Offered QoS profiles stored with the topic.
        type_hash: ``RIHS01_...`` hash, if stored.
        encoding: Message encoding (``cdr``).
        channels: ``(file index, channel id)`` pairs carrying the topic.
    """

    name: str
    msgtype: str
    message_count: int = 0
    qos: list[Qos] = field(default_factory=list)
    type_hash: str = ''
    encoding: str = 'cdr'
    channels: list[tuple[int, int]] = field(default_factory=list)


def _split_key(path: Path) -> tuple[str, int]:
    match = re.search(r'_(\d+)\.mcap$', path.name)
    return (path.name[: match.start()] if match else path.stem, int(match.group(1)) if match else -1)


class Bag:
    """An opened bag; create with :func:`open_bag`.

    Files are opened per read, so the object holds no file handles (it can
    still be used as a context manager).  The structure is read once, at open:
    a file still being recorded can be read up to where it was then; a file
    replaced since (e.g. by :func:`~delay_control.bag.recover.recover_bag`)
    raises :class:`~delay_control.bag.errors.CorruptBagError` -- open it again.
    """

    def __init__(self, path: Path, files: Sequence[McapFile], metadata: dict[str, Any] | None) -> None:
        """Wrap parsed files (use :func:`open_bag` instead)."""
        self.path = path
        self.files = list(files)
        self.metadata_yaml = metadata
        self.topics: dict[str, TopicInfo] = self._collect_topics()

    def _collect_topics(self) -> dict[str, TopicInfo]:
        from_yaml = {t.name: t for t in topics_from_metadata(self.metadata_yaml or {})}
        topics: dict[str, TopicInfo] = {}
        for fi, mf in enumerate(self.files):
            for cid, ch in sorted(mf.channels.items()):
                schema = mf.schemas.get(ch.schema_id)
                fallback = from_yaml[ch.topic].msgtype if ch.topic in from_yaml else ''
                msgtype = schema.name if schema is not None else fallback
                info = topics.get(ch.topic)
                if info is None:
                    meta = ch.metadata
                    info = topics[ch.topic] = TopicInfo(
                        ch.topic,
                        msgtype,
                        qos=qos_from_yaml(meta.get('offered_qos_profiles')),
                        type_hash=meta.get('topic_type_hash', ''),
                        encoding=ch.message_encoding,
                    )
                    if ch.topic in from_yaml:
                        info.qos = info.qos or from_yaml[ch.topic].qos
                        info.type_hash = info.type_hash or from_yaml[ch.topic].type_hash
                info.channels.append((fi, cid))
                info.message_count += mf.counts.get(cid, 0)
        # Topics listed in metadata.yaml without a channel in the files (no messages).
        for name, entry in from_yaml.items():
            topics.setdefault(name, TopicInfo(name, entry.msgtype, 0, entry.qos, entry.type_hash))
        return topics

    # -- summary ----------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Readable messages in the bag."""
        return sum(mf.message_count for mf in self.files)

    @property
    def start_ns(self) -> int:
        """Earliest log time (0 for an empty bag)."""
        return min((mf.start_ns for mf in self.files if mf.message_count), default=0)

    @property
    def end_ns(self) -> int:
        """Latest log time (0 for an empty bag)."""
        return max((mf.end_ns for mf in self.files if mf.message_count), default=0)

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``."""
        return self.end_ns - self.start_ns

    @property
    def truncated(self) -> bool:
        """Whether a file ends before its footer (e.g. the recorder was killed)."""
        return any(mf.report is not None and mf.report.truncated for mf in self.files)

    @property
    def reports(self) -> list[ScanReport]:
        """Per-file account of what was read (bytes, messages, last good time)."""
        return [mf.report for mf in self.files if mf.report is not None]

    def metadata_records(self, name: str) -> list[dict[str, str]]:
        """Contents of the MCAP metadata records called ``name``, over all files."""
        return [dict(data) for mf in self.files for rec_name, data in mf.metadata if rec_name == name]

    @property
    def config(self) -> Any:
        """The stored experiment configuration (parsed JSON), or ``None``.

        Taken from the MCAP metadata record ``delay_control``, else from
        ``custom_data`` of ``metadata.yaml``.
        """
        texts = [rec[CONFIG_KEY] for rec in self.metadata_records(CONFIG_RECORD) if CONFIG_KEY in rec]
        custom = (self.metadata_yaml or {}).get('custom_data') or {}
        if not texts and CONFIG_KEY in custom:
            texts = [custom[CONFIG_KEY]]
        if not texts:
            return None
        try:
            return json.loads(texts[0])
        except (TypeError, ValueError):
            return texts[0]

    @property
    def recovery(self) -> dict[str, str] | None:
        """What :func:`delay_control.bag.recover.recover_bag` recorded, if the bag was repaired."""
        records = self.metadata_records(RECOVERY_RECORD)
        return records[-1] if records else None

    @cached_property
    def typestore(self) -> Typestore:
        """Typestore built from the schemas in the bag (Jazzy for what they lack)."""
        seen: dict[str, tuple[str, str, str]] = {}
        for mf in self.files:
            for schema in mf.schemas.values():
                seen.setdefault(schema.name, (schema.name, schema.encoding, schema.data.decode(errors='replace')))
        store = typestore_from_schemas(seen.values())
        missing = [t.msgtype for t in self.topics.values() if t.msgtype and t.msgtype not in store.fielddefs]
        if missing:
            store = typestore_from_schemas([*seen.values(), *((m, '', '') for m in missing)])
        return store

    def topic(self, name: str) -> TopicInfo:
        """Return the info of one topic.

        Raises:
            TopicNotFoundError: The topic is not in the bag (the message lists those that are).
        """
        try:
            return self.topics[name]
        except KeyError:
            listing = ', '.join(f'{t} ({i.msgtype})' for t, i in sorted(self.topics.items())) or 'none'
            msg = f'topic {name!r} is not in bag {self.path}; topics: {listing}'
            raise TopicNotFoundError(msg) from None

    # -- reading ----------------------------------------------------------------

    def _require_messages(self) -> None:
        if self.message_count == 0:
            why = ''
            if self.truncated:
                why = ' (truncated: ' + '; '.join(r.reason for r in self.reports if r.truncated) + ')'
            msg = f'bag {self.path} holds no messages{why}; topics: {", ".join(sorted(self.topics)) or "none"}'
            raise EmptyBagError(msg)

    def read_raw(self, topics: Sequence[str]) -> dict[str, RawMessages]:
        """Read the serialised messages of several topics in one pass.

        Raises:
            TopicNotFoundError: A topic is not in the bag.
            EmptyBagError: The bag holds no messages.
        """
        infos = {name: self.topic(name) for name in topics}
        self._require_messages()
        batches: dict[str, list[Any]] = {name: [] for name in infos}
        for fi, mf in enumerate(self.files):
            owner = {cid: name for name, info in infos.items() for f, cid in info.channels if f == fi}
            if owner:
                for cid, batch in mf.batches(owner):
                    batches[owner[cid]].append(batch)
        return {name: RawMessages.concat(name, infos[name].msgtype, batches[name]) for name in infos}

    def raw(self, topic: str) -> RawMessages:
        """Read the serialised messages of one topic (see :meth:`read_raw`)."""
        return self.read_raw([topic])[topic]

    def joint_states(self, topic: str, joints: Sequence[str] | None = None) -> JointStateArrays:
        """Decode a ``sensor_msgs/msg/JointState`` topic (columns by joint name).

        Args:
            topic: Topic name.
            joints: Column order; default all joints in order of first appearance.
        """
        return decode_joint_states(self.raw(topic), self.typestore, joints)

    def joint_trajectory(self, topic: str, joints: Sequence[str] | None = None) -> JointTrajectoryArrays:
        """Decode the first point of a ``trajectory_msgs/msg/JointTrajectory`` topic."""
        return decode_joint_trajectory(self.raw(topic), self.typestore, joints)

    def multi_array(self, topic: str) -> MultiArrayArrays:
        """Decode a ``std_msgs/msg/Float64MultiArray`` topic to ``(N, K)``."""
        return decode_multi_array(self.raw(topic), self.typestore)

    def diagnostics(self, topic: str) -> list[DiagnosticsSample]:
        """Decode a ``diagnostic_msgs/msg/DiagnosticArray`` topic (per message)."""
        return decode_diagnostics(self.raw(topic), self.typestore)

    def decode(self, topic: str, **options: Any) -> Any:
        """Decode a topic with the decoder of its type (options go to the decoder).

        Raises:
            UnknownTypeError: No array decoder for the topic's type.
        """
        info = self.topic(topic)
        return decoder_for(info.msgtype, topic)(self.raw(topic), self.typestore, **options)

    def messages(self, topics: str | Sequence[str] | None = None) -> Iterator[tuple[str, int, int, Any]]:
        """Deserialise messages one by one with rosbags: ``(topic, log_ns, publish_ns, msg)``.

        Messages come chunk by chunk in file order, sorted by log time within a
        chunk (log-time order overall for rosbag2 and this package's bags).

        Raises:
            TopicNotFoundError: A topic is not in the bag.
            DecodeError: A message does not deserialise.
        """
        names = list(self.topics) if topics is None else [topics] if isinstance(topics, str) else list(topics)
        infos = {name: self.topic(name) for name in names}
        store = self.typestore
        for fi, mf in enumerate(self.files):
            owner = {cid: name for name, info in infos.items() for f, cid in info.channels if f == fi}
            if not owner:
                continue
            for cid, batch in mf.batches(owner):
                name = owner[cid]
                msgtype = infos[name].msgtype
                for i in np.argsort(batch.log_time, kind='stable').tolist():
                    try:
                        msg = store.deserialize_cdr(batch.payload(i), msgtype)
                    except Exception as exc:
                        text = f'a {msgtype} message of topic {name} does not deserialise: {exc}'
                        raise DecodeError(text) from exc
                    yield name, int(batch.log_time[i]), int(batch.publish_time[i]), msg

    def info(self) -> dict[str, Any]:
        """Summary dict (see :func:`delay_control.bag.info.bag_info`)."""
        from .info import bag_info

        return bag_info(self)

    def __repr__(self) -> str:
        """Short description."""
        state = ', truncated' if self.truncated else ''
        return f'<Bag {self.path}: {len(self.topics)} topics, {self.message_count} messages{state}>'

    def __enter__(self) -> Bag:
        """Return self."""
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Nothing to release: files are opened per read."""


def bag_files(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """Resolve a bag path to ``(bag path, mcap files, metadata.yaml mapping or None)``.

    Raises:
        NotABagError: Nothing bag-like at ``path``.
        UnsupportedBagError: A sqlite3 bag, or rosbag2 file compression.
    """
    p = Path(path)
    if not p.exists():
        msg = f'{p} does not exist'
        raise NotABagError(msg)
    if p.is_file() and p.name == 'metadata.yaml':
        p = p.parent
    if p.is_file():
        if p.suffix == '.db3':
            msg = f'{p} is a sqlite3 bag; only mcap is supported (try `ros2 bag convert`)'
            raise UnsupportedBagError(msg)
        return p, [p], None
    meta = read_metadata_file(p)
    if meta is not None:
        files = [p / Path(str(x)).name for x in meta.get('relative_file_paths') or []]
        if missing := [f.name for f in files if not f.is_file()]:
            msg = f'bag {p}: metadata.yaml lists files that are missing: {", ".join(missing)}'
            raise NotABagError(msg)
        if files:
            return p, files, meta
    files = sorted(p.glob('*.mcap'), key=_split_key)
    if not files:
        if any(p.glob('*.db3')):
            msg = f'{p} is a sqlite3 bag; only mcap is supported (try `ros2 bag convert`)'
            raise UnsupportedBagError(msg)
        msg = f'{p} is not a bag: no metadata.yaml and no .mcap file in it'
        raise NotABagError(msg)
    return p, files, meta


def open_bag(path: str | os.PathLike[str], *, force_scan: bool = False, validate_crcs: bool = False) -> Bag:
    """Open a bag directory or ``.mcap`` file for reading.

    Files cut short (no summary/footer) are scanned up to their first
    incomplete record; :attr:`Bag.truncated` and :attr:`Bag.reports` tell what
    was recovered.

    Args:
        path: Bag directory, its ``metadata.yaml``, or an ``.mcap`` file.
        force_scan: Ignore MCAP summaries and scan the data sections.
        validate_crcs: Check chunk CRCs of complete files as well (scans always do).

    Raises:
        NotABagError: Not a bag.
        UnsupportedBagError: A bag form this reader does not handle.
    """
    root, files, meta = bag_files(path)
    return Bag(root, [McapFile.open(f, force_scan=force_scan, validate_crcs=validate_crcs) for f in files], meta)
