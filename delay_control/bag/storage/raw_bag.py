"""A bag's files as one: topics, counts, times, stored configuration, and serialised messages per topic.

The contents of the MCAP files are the truth for topics, counts and times; ``metadata.yaml`` only adds
the file list, ``custom_data`` and what a topic without messages is. Nothing here decodes a message:
:class:`delay_control.bag.reader.Bag` adds that.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Self

from ..errors import EmptyBagError, TopicNotFoundError
from .metadata import CONFIG_KEY, CONFIG_RECORD, CUSTOM_RECORD, RECOVERY_RECORD, TopicEntry, topics_from_metadata
from .qos import qos_from_yaml
from .records import RawMessages

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence
    from pathlib import Path
    from types import TracebackType

    from .mcap_file import McapFile, ScanReport
    from .records import MessageBatch


@dataclass
class TopicInfo(TopicEntry):
    """One topic of a bag: a ``metadata.yaml`` entry, counted from the files, and where it is.

    Attributes:
        channels: ``(file index, channel id)`` pairs carrying the topic.
    """

    channels: list[tuple[int, int]] = field(default_factory=list)


class RawBag:
    """The files of one bag, read as one (open with :func:`delay_control.bag.storage.files.open_files`).

    Files are opened per read, so the object holds no file handles (it can still be used as a context
    manager). The structure is read once, at open: a file still being recorded can be read up to where
    it was then; a file replaced since (e.g. by :func:`~delay_control.bag.storage.recover.recover_bag`)
    raises :class:`~delay_control.bag.errors.CorruptBagError` -- open it again.
    """

    def __init__(self, path: Path, files: Sequence[McapFile], metadata: dict[str, Any] | None) -> None:
        """Wrap opened files."""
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

    def custom(self, key: str) -> str | None:
        """One ``custom_data`` entry a writer added (``BagWriter.custom``): metadata.yaml's (written last, and
        ``run`` may add to it), else the MCAP record (a bag whose metadata.yaml was lost)."""
        value = ((self.metadata_yaml or {}).get('custom_data') or {}).get(key)
        if isinstance(value, str):
            return value
        for rec in self.metadata_records(CUSTOM_RECORD):
            if key in rec:
                return rec[key]
        return None

    @property
    def recovery(self) -> dict[str, str] | None:
        """What :func:`delay_control.bag.storage.recover.recover_bag` recorded, if the bag was repaired."""
        records = self.metadata_records(RECOVERY_RECORD)
        return records[-1] if records else None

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

    def require_messages(self) -> None:
        """Raise :class:`~delay_control.bag.errors.EmptyBagError` if the bag holds no message."""
        if self.message_count == 0:
            why = ''
            if self.truncated:
                why = ' (truncated: ' + '; '.join(r.reason for r in self.reports if r.truncated) + ')'
            msg = f'bag {self.path} holds no messages{why}; topics: {", ".join(sorted(self.topics)) or "none"}'
            raise EmptyBagError(msg)

    def batches(self, infos: dict[str, TopicInfo]) -> Iterator[tuple[str, MessageBatch]]:
        """Yield ``(topic, batch)`` for the given topics, file by file, block by block."""
        for fi, mf in enumerate(self.files):
            owner = {cid: name for name, info in infos.items() for f, cid in info.channels if f == fi}
            if owner:
                for cid, batch in mf.batches(owner):
                    yield owner[cid], batch

    def read_raw(self, topics: Sequence[str]) -> dict[str, RawMessages]:
        """Read the serialised messages of several topics in one pass.

        Raises:
            TopicNotFoundError: A topic is not in the bag.
            EmptyBagError: The bag holds no messages.
        """
        infos = {name: self.topic(name) for name in topics}
        self.require_messages()
        batches: dict[str, list[MessageBatch]] = {name: [] for name in infos}
        for name, batch in self.batches(infos):
            batches[name].append(batch)
        return {name: RawMessages.concat(name, infos[name].msgtype, batches[name]) for name in infos}

    def raw(self, topic: str) -> RawMessages:
        """Read the serialised messages of one topic (see :meth:`read_raw`)."""
        return self.read_raw([topic])[topic]

    def __repr__(self) -> str:
        """Short description."""
        state = ', truncated' if self.truncated else ''
        return f'<{type(self).__name__} {self.path}: {len(self.topics)} topics, {self.message_count} messages{state}>'

    def __enter__(self) -> Self:
        """Return self."""
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Nothing to release: files are opened per read."""
