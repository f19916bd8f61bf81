"""Crash-safe rosbag2-compatible MCAP writer (no rclpy), laid out as ``ros2 bag record -s mcap`` of Jazzy.

So ``ros2 bag info/play/reindex``, Foxglove and PlotJuggler open the result; :class:`BagWriter` lists the
layout. :meth:`BagWriter.write` only queues a message; a writer thread takes the queue every few
milliseconds, as rosbag2's cache consumer does, so a caller is never held while a chunk is compressed
and written (25-50 ms of CPU for a second of the loop's topics): a recorder's executor keeps taking
messages, and their log times stay the times they arrived. Crash safety: the open chunk is closed and
handed to the OS whenever it is ``chunk_size`` bytes long and at the latest ``flush_interval`` seconds
after its first message arrived. A recorder killed with SIGKILL therefore loses at most the last
``flush_interval`` seconds (and the few milliseconds queued); the file then has no summary, footer nor
``metadata.yaml``, and :func:`delay_control.bag.open_bag` / :func:`delay_control.bag.recover_bag` read or
repair it.
"""

from __future__ import annotations

import importlib.util
import json
import os
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap.writer import __version__ as mcap_version

from ... import __version__
from ..messages.schemas import jazzy_typestore, message_definition, type_hash
from ..errors import BagWriteError
from .metadata import (
    CONFIG_KEY,
    CONFIG_RECORD,
    CUSTOM_RECORD,
    ROSBAG2_RECORD,
    FileEntry,
    TopicEntry,
    build_metadata,
    rosbag2_record,
    write_metadata_file,
)
from .qos import Qos, normalize_qos, qos_to_yaml

if TYPE_CHECKING:
    from collections.abc import Sequence
    from types import TracebackType

    from rosbags.typesys.store import Typestore

# rosbag2 keeps libmcap's default 'libmcap <version>'; same '<library> <version>' form here.
LIBRARY = f'delay_control.bag {__version__} (mcap-python {mcap_version})'
_MESSAGE_OVERHEAD = 31  # record opcode+length (9) + message header (22)
#: How often the writer thread takes the queue, s.
_POLL = 0.005
#: Queued bytes from which write() writes the queue itself: a producer faster than the thread (a bag
#: written offline) is held back, and memory stays bounded.
_QUEUE_LIMIT = 8 << 20
_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}


def config_json(config: dict[str, Any] | None) -> str:
    """Serialise an experiment configuration (JSON, sorted keys, non-JSON values as str)."""
    return json.dumps(config or {}, sort_keys=True, default=str)


class BagWriter:
    """Write a rosbag2 (MCAP) bag from already-serialised CDR messages.

    Thread-safe; use as a context manager or call :meth:`close`. On disk:

    * a directory ``<dir>/`` holding ``<dir>_0.mcap`` (the name ``ros2 bag
      reindex`` expects) and, once closed, ``metadata.yaml`` (version 9);
    * MCAP header profile ``ros2``; one schema per type, encoding ``ros2msg``
      (see :mod:`delay_control.bag.messages.schemas`); channels with message encoding
      ``cdr`` and metadata ``offered_qos_profiles`` (YAML string) and
      ``topic_type_hash`` (``RIHS01_...``), as the Jazzy storage plugin;
    * messages with log time = receive time, publish time = send time and a
      per-topic sequence counter (as the MCAP spec asks of recorders);
    * on close, a metadata record ``rosbag2`` with ``ROS_DISTRO`` (as the MCAP
      storage plugin) and ``serialized_metadata`` (the content of ``metadata.yaml``),
      then summary and footer;
    * chunks compressed inside MCAP (zstd by default), hence ``compression_format``
      and ``compression_mode`` are empty in ``metadata.yaml``, as rosbag2 does for
      MCAP storage-level compression;
    * additions of this package: a metadata record ``delay_control`` written first
      (key ``delay_control.config``: the experiment configuration as JSON) and the
      same JSON in ``custom_data`` of ``metadata.yaml``, so a bag explains itself.

    Example:
        >>> with BagWriter('run1', config={'delay': 0.1}) as bag:   # doctest: +SKIP
        ...     bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        ...     bag.write('/joint_states', stamp_ns, cdr_bytes)
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str | None = 'zstd',
        chunk_size: int = 1 << 20,
        flush_interval: float = 1.0,
        config: dict[str, Any] | None = None,
        fsync: bool = False,
        typestore: Typestore | None = None,
    ) -> None:
        """Create the bag directory and start the MCAP file.

        Args:
            path: Bag directory to create; it must not exist or be empty.
            compression: Chunk compression ``'zstd'`` (default), ``'lz4'`` or ``None``/``'none'``.
            chunk_size: Uncompressed bytes after which a chunk is closed.
            flush_interval: Longest time in seconds a message waits in memory.
            config: Experiment configuration, stored as JSON in the bag.
            fsync: Also ``fsync`` at every flush (survives power loss, costs I/O).
            typestore: rosbags typestore for definitions (default: ROS 2 Jazzy).

        Raises:
            BagWriteError: The target exists and is not empty, or an argument is invalid.
        """
        key = (compression or 'none').lower()
        if key not in _COMPRESSION:
            msg = f'compression must be one of zstd, lz4, none; got {compression!r}'
            raise BagWriteError(msg)
        module = {'zstd': 'zstandard', 'lz4': 'lz4'}.get(key)
        if module and importlib.util.find_spec(module) is None:
            msg = f'{key} compression needs the Python package {module!r}; install it or pick another'
            raise BagWriteError(msg)
        if flush_interval <= 0 or chunk_size <= 0:
            msg = f'flush_interval and chunk_size must be positive; got {flush_interval}, {chunk_size}'
            raise BagWriteError(msg)
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            msg = f'{self.path} exists already; a bag is never written over'
            raise BagWriteError(msg)
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        self.compression = key
        self.config = dict(config) if config is not None else None
        #: Further ``custom_data`` (text by key), set any time before :meth:`close` (e.g. who published what).
        self.custom: dict[str, str] = {}
        self._chunk_size = int(chunk_size)
        self._interval = float(flush_interval)
        self._fsync = fsync
        self._store = jazzy_typestore() if typestore is None else typestore

        self._lock = threading.Lock()  # the queue, the counts, the topics: held for microseconds
        self._mcap_lock = threading.Lock()  # the MCAP writer and the file: held while a chunk is written
        self._queue: list[tuple[int, int, int, int, bytes, float]] = []
        self._queued = 0  # bytes
        self._error: BaseException | None = None
        self._file = self.mcap_path.open('xb')
        # The mcap writer never closes chunks itself: this class decides when (see _write_queued()).
        self._mcap = McapWriter(self._file, chunk_size=1 << 62, compression=_COMPRESSION[key])
        self._mcap.start(profile=Profile.ROS2, library=LIBRARY)
        if self.config is not None:
            self._mcap.add_metadata(CONFIG_RECORD, {CONFIG_KEY: config_json(self.config)})
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, int] = {}
        self._entries: dict[int, TopicEntry] = {}
        self._counts: dict[int, int] = {}
        self._start = 2**63 - 1
        self._end = 0
        self._pending = 0
        self._pending_since = 0.0
        self._closed = False
        self._flush_locked(force=True)

        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._consume, name=f'bag-write:{self.path.name}', daemon=True)
        self._thread.start()

    # -- topics -----------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        msgtype: str,
        qos: Qos | Sequence[Qos] | None = None,
        *,
        msgdef: str | None = None,
        type_description_hash: str | None = None,
    ) -> int:
        """Register a topic; return its channel id (for fast :meth:`write` calls).

        Adding the same topic with the same type again returns the existing id.

        Args:
            name: Topic name, e.g. ``'/joint_states'``.
            msgtype: Full type name, e.g. ``'sensor_msgs/msg/JointState'``.
            qos: Offered QoS profile(s); default one :class:`Qos`.
            msgdef: ``ros2msg`` definition text for types unknown to the typestore.
            type_description_hash: ``RIHS01_...`` hash to store with ``msgdef``.

        Raises:
            BagWriteError: Closed writer, or the topic exists with another type.
            UnknownTypeError: Type unknown and no ``msgdef`` given.
        """
        with self._mcap_lock, self._lock:
            self._check_open()
            if name in self._topics:
                cid = self._topics[name]
                if self._entries[cid].msgtype != msgtype:
                    msg = f'topic {name!r} already has type {self._entries[cid].msgtype}, not {msgtype}'
                    raise BagWriteError(msg)
                return cid
            text = msgdef if msgdef is not None else message_definition(msgtype, self._store)
            if type_description_hash is None:
                type_description_hash = '' if msgdef is not None else type_hash(msgtype, self._store)
            if msgtype not in self._schemas:
                self._schemas[msgtype] = self._mcap.register_schema(
                    name=msgtype, encoding=SchemaEncoding.ROS2, data=text.encode()
                )
            profiles = normalize_qos(qos)
            cid = self._mcap.register_channel(
                topic=name,
                message_encoding=MessageEncoding.CDR,
                schema_id=self._schemas[msgtype],
                metadata={'offered_qos_profiles': qos_to_yaml(profiles), 'topic_type_hash': type_description_hash},
            )
            self._topics[name] = cid
            self._entries[cid] = TopicEntry(name, msgtype, 0, profiles, type_description_hash)
            self._counts[cid] = 0
            return cid

    @property
    def topics(self) -> dict[str, str]:
        """Mapping topic name -> message type of the registered topics."""
        return {e.name: e.msgtype for e in self._entries.values()}

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {self._entries[cid].name: n for cid, n in self._counts.items()}

    # -- hot path ---------------------------------------------------------------

    def write(
        self,
        topic: str | int,
        timestamp_ns: int,
        data: bytes | bytearray | memoryview,
        publish_time_ns: int | None = None,
    ) -> None:
        """Queue one serialised message (nothing is deserialised); the writer thread writes it.

        Args:
            topic: Topic name or the id returned by :meth:`add_topic`.
            timestamp_ns: Receive (log) time in ns since the epoch.
            data: CDR bytes, e.g. from ``rclpy.serialization.serialize_message``.
            publish_time_ns: Send time; defaults to ``timestamp_ns``.

        Raises:
            BagWriteError: Closed writer, unknown topic, or the writer thread failed (disk full, ...).
        """
        with self._lock:
            if self._closed:
                self._check_open()
            self._check_writing()
            cid = self._topics.get(topic) if isinstance(topic, str) else topic
            if cid not in self._counts:
                msg = f'topic {topic!r} was not added; known: {sorted(self._topics)}'
                raise BagWriteError(msg)
            stamp = int(timestamp_ns)
            seq = self._counts[cid] & 0xFFFFFFFF  # recorder-assigned counter per topic
            self._counts[cid] += 1
            self._start = min(self._start, stamp)
            self._end = max(self._end, stamp)
            self._queue.append((cid, stamp, stamp if publish_time_ns is None else int(publish_time_ns), seq,
                                data if isinstance(data, bytes) else bytes(data), time.monotonic()))
            self._queued += len(data)
            behind = self._queued >= _QUEUE_LIMIT
        if behind:
            self._write_queued()

    def flush(self) -> None:
        """Write what is queued, close the open chunk and hand everything to the OS now."""
        with self._lock:
            if self._closed:
                return
        self._write_queued(force=True)

    def _check_writing(self) -> None:
        if self._error is not None:
            msg = f'bag {self.path}: writing failed: {type(self._error).__name__}: {self._error}'
            raise BagWriteError(msg) from self._error

    def _write_queued(self, *, force: bool = False) -> None:
        """Write the queue into the open chunk; close it when full, ``flush_interval`` old, or ``force``."""
        with self._mcap_lock:
            self._check_writing()
            with self._lock:
                batch, self._queue = self._queue, []
                self._queued = 0
            try:
                for cid, log_time, publish_time, seq, data, arrived in batch:
                    self._mcap.add_message(channel_id=cid, log_time=log_time, data=data,
                                           publish_time=publish_time, sequence=seq)
                    if not self._pending:
                        self._pending_since = arrived
                    self._pending += _MESSAGE_OVERHEAD + len(data)
                    if self._pending >= self._chunk_size:
                        self._flush_locked()
                if force or (self._pending and time.monotonic() - self._pending_since >= self._interval):
                    self._flush_locked(force=force)
            except BaseException as err:
                self._error = err
                raise

    def _flush_locked(self, *, force: bool = False) -> None:
        if self._pending or force:
            self._mcap.flush()  # closes the chunk (if any) and flushes the file object
            if self._fsync:
                os.fsync(self._file.fileno())
        self._pending = 0

    def _consume(self) -> None:
        # The writer thread: the queue every _POLL s, until close() (which writes what is left).
        while not self._stop.wait(_POLL):
            try:
                self._write_queued()
            except BaseException:  # noqa: BLE001 - kept in _error: the next write(), flush() or close() raises it
                return

    # -- closing ----------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            msg = f'bag {self.path} is closed'
            raise BagWriteError(msg)

    def metadata(self) -> dict[str, Any]:
        """Return the ``metadata.yaml`` mapping for the messages written so far."""
        count = sum(self._counts.values())
        start = self._start if count else 0
        duration = self._end - self._start if count else 0
        topics = [
            TopicEntry(e.name, e.msgtype, self._counts[cid], e.qos, e.type_hash) for cid, e in self._entries.items()
        ]
        custom = {CONFIG_KEY: config_json(self.config)} if self.config is not None else {}
        custom.update(self.custom)
        return build_metadata(
            topics=topics,
            files=[FileEntry(self.mcap_path.name, start, duration, count)],
            custom_data=custom,
        )

    def close(self) -> None:
        """Finish the MCAP file (summary, index, footer) and write ``metadata.yaml``.

        Calling it again does nothing.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
        try:
            self._write_queued()  # what the thread had not taken yet
        except BaseException:
            self._file.close()
            raise
        info = self.metadata()
        if self.custom:
            self._mcap.add_metadata(CUSTOM_RECORD, dict(self.custom))
        self._mcap.add_metadata(ROSBAG2_RECORD, rosbag2_record(info))
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        write_metadata_file(self.path, info)

    def __enter__(self) -> BagWriter:
        """Return self."""
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close the bag, also after an exception: what was recorded is kept."""
        self.close()
