"""One MCAP file behind one interface, whichever way its structure was read.

:class:`McapFile` holds what was found (schemas, channels, metadata, the blocks of messages and their
counts) and reads messages block by block as arrays. Two subclasses find the structure, as the ``mcap``
library's ``SeekingReader`` and ``NonSeekingReader`` do: :class:`~.indexed.IndexedMcap` from the summary
of a complete file, :class:`~.streamed.StreamedMcap` by walking a file cut short; ``open_mcap``
(:mod:`.files`) picks one. Blocks without a wanted channel are skipped, and a chunk's Message Index
records, when trusted, locate the wanted messages without walking the chunk.
"""

from __future__ import annotations

import os
import struct
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.opcode import Opcode

from ..errors import CorruptBagError
from .chunks import read_record, unpack_chunk
from .records import MSG_HEADER, REC, MessageBatch, extract, gather_uint, scan_records

if TYPE_CHECKING:
    from collections.abc import Collection, Iterator
    from typing import BinaryIO

    from mcap.records import Channel, Schema


@dataclass
class Block:
    """A run of message records: one chunk, or top-level messages outside chunks.

    Attributes:
        offset: File offset of the chunk record (or of the first top-level record).
        length: Bytes the block occupies in the file.
        compression: Chunk compression (``''``, ``'zstd'``, ``'lz4'``); ``None`` for top-level records.
        start_ns: Earliest log time in the block.
        end_ns: Latest log time in the block.
        index_region: ``(offset, length)`` of the Message Index records after the chunk.
        index_offsets: Channel id -> file offset of its Message Index record; ``None``
            when the chunk has no (trustworthy) index.
        counts: Messages per channel, when known (streaming scan).
    """

    offset: int
    length: int
    compression: str | None
    start_ns: int
    end_ns: int
    index_region: tuple[int, int] = (0, 0)
    index_offsets: dict[int, int] | None = None
    counts: dict[int, int] | None = None

    def may_hold(self, channels: Collection[int]) -> bool:
        """Whether the block can contain a message of one of ``channels``."""
        if self.counts is not None:
            return any(self.counts.get(c) for c in channels)
        if self.index_offsets is not None:
            return any(c in self.index_offsets for c in channels)
        return True


@dataclass
class ScanReport:
    """How much of a file could be read.

    Attributes:
        truncated: The file ends before its footer (or in a damaged record).
        reason: Why reading stopped, in words; ``''`` for complete files.
        bytes_valid: Offset just past the last intact record.
        file_size: Size of the file in bytes.
        messages: Messages in the intact part.
        last_log_time_ns: Latest log time among them (``None`` without messages).
        chunks: Intact chunks.
        indexed: The summary section was used (complete file).
    """

    truncated: bool
    reason: str
    bytes_valid: int
    file_size: int
    messages: int
    last_log_time_ns: int | None
    chunks: int
    indexed: bool

    @property
    def fraction_valid(self) -> float:
        """Share of the file's bytes that were read back."""
        return self.bytes_valid / self.file_size if self.file_size else 0.0

    def as_dict(self) -> dict[str, Any]:
        """Plain-dict form (for JSON and :func:`delay_control.bag.storage.info.bag_info`)."""
        return {
            'truncated': self.truncated,
            'reason': self.reason,
            'bytes_valid': self.bytes_valid,
            'file_size': self.file_size,
            'messages': self.messages,
            'last_log_time_ns': self.last_log_time_ns,
            'chunks': self.chunks,
            'indexed': self.indexed,
        }


class McapFile(ABC):
    """Contents of one MCAP file: its structure, read at open, and its messages, read per call.

    Create with :func:`delay_control.bag.storage.files.open_mcap`; then :meth:`batches` yields the
    messages of chosen channels and :meth:`all_messages` every message.
    """

    def __init__(self, path: Path, *, validate_crcs: bool = False) -> None:
        """An empty file description; :meth:`read` fills it in."""
        self.path = Path(path)
        stat = self.path.stat()
        self.size = stat.st_size
        self._identity = (stat.st_dev, stat.st_ino)
        self.validate_crcs = validate_crcs
        self.profile = ''
        self.library = ''
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.blocks: list[Block] = []
        self.counts: dict[int, int] = {}
        self.start_ns = 0
        self.end_ns = 0
        self.compressions: set[str] = set()
        self.report: ScanReport | None = None

    def read(self, f: BinaryIO) -> bool:
        """Read the structure from ``f`` (its magic checked); ``False`` if this way cannot read the file."""
        self._read_header(f)
        return self._read_structure(f)

    @abstractmethod
    def _read_structure(self, f: BinaryIO) -> bool:
        """Schemas, channels, metadata, blocks, counts and :attr:`report`, the way of the subclass."""

    @property
    @abstractmethod
    def check_crcs(self) -> bool:
        """Whether chunk CRCs are checked when messages are read."""

    @property
    def message_count(self) -> int:
        """Messages in the readable part of the file."""
        return sum(self.counts.values())

    def _read_header(self, f: BinaryIO) -> None:
        # Profile and library from the Header record, if it is complete.
        f.seek(8)
        head = f.read(9)
        if len(head) == 9:
            op, length = REC.unpack(head)
            if op == Opcode.HEADER and 8 + 9 + length <= self.size:
                header = read_record(op, f.read(length))
                self.profile, self.library = header.profile, header.library

    # -- messages ---------------------------------------------------------------

    def _load(self, f: BinaryIO, block: Block) -> bytes:
        f.seek(block.offset)
        body = f.read(block.length)
        if len(body) != block.length:
            msg = f'{self.path}: block at offset {block.offset} is cut short'
            raise CorruptBagError(msg)
        if block.compression is None:
            return body
        return unpack_chunk(memoryview(body)[9:], block.offset, check=self.check_crcs)[0]

    def _indexed_offsets(
        self, f: BinaryIO, block: Block, channels: Collection[int], buf: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        assert block.index_offsets is not None
        present = [c for c in channels if c in block.index_offsets]
        if not present:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.uint16)
        start, length = block.index_region
        f.seek(start)
        region = f.read(length)
        parts = []
        for cid in present:
            rel = block.index_offsets[cid] - start
            if rel < 0 or rel + 15 > len(region):
                return None
            op, _, rec_cid, nbytes = struct.unpack_from('<BQHI', region, rel)
            if op != Opcode.MESSAGE_INDEX or rec_cid != cid or rel + 15 + nbytes > len(region):
                return None
            pairs = np.frombuffer(region, dtype='<u8', count=nbytes // 8, offset=rel + 15)
            parts.append(pairs[1::2].astype(np.int64))
        offs = parts[0] if len(parts) == 1 else np.concatenate(parts)
        if offs.size > 1 and (np.diff(offs) < 0).any():
            offs = np.sort(offs)
        # Cheap sanity check: every indexed offset must start a message of a wanted channel.
        if offs.size and (offs.min() < 0 or offs[-1] + MSG_HEADER > buf.size or (buf[offs] != Opcode.MESSAGE).any()):
            return None
        cids = gather_uint(buf, offs + 9, 2, '<u2')
        ok = (cids == present[0]).all() if len(present) == 1 else np.isin(cids, present).all()
        return (offs, cids) if ok else None

    def _located(self, channels: Collection[int] | None) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        # (chunk bytes, record offsets of wanted messages in file order, their channel ids)
        wanted = set(self.channels) | set(self.counts) if channels is None else set(channels)
        with self.path.open('rb') as f:
            stat = os.fstat(f.fileno())
            # A file still being recorded may grow; replaced or shrunk, the offsets read at open are void.
            if (stat.st_dev, stat.st_ino) != self._identity or stat.st_size < self.size:
                msg = f'{self.path} was replaced or shrunk since it was opened; open the bag again'
                raise CorruptBagError(msg)
            for block in self.blocks:
                if not block.may_hold(wanted):
                    continue
                data = self._load(f, block)
                buf = np.frombuffer(data, dtype=np.uint8)
                found = self._indexed_offsets(f, block, wanted, buf) if block.index_offsets is not None else None
                if found is None:
                    offs = np.asarray(scan_records(data)[0], dtype=np.int64)
                    cids = gather_uint(buf, offs + 9, 2, '<u2') if offs.size else np.zeros(0, dtype=np.uint16)
                    if offs.size and channels is not None:
                        keep = np.isin(cids, list(wanted))
                        offs, cids = offs[keep], cids[keep]
                    found = offs, cids
                if found[0].size:
                    yield buf, found[0], found[1]

    def batches(self, channels: Collection[int]) -> Iterator[tuple[int, MessageBatch]]:
        """Yield ``(channel id, batch)`` for the wanted channels, block by block in file order.

        Memory holds one decompressed chunk at a time plus the batches yielded.

        Raises:
            CorruptBagError: A chunk of a complete file is damaged.
        """
        for buf, offs, cids in self._located(channels):
            present = np.unique(cids)
            if present.size == 1:
                yield int(present[0]), extract(buf, offs)
                continue
            for cid in present.tolist():
                yield cid, extract(buf, offs[cids == cid])

    def all_messages(self) -> Iterator[MessageBatch]:
        """Yield every message, one batch per block, channels interleaved as in the file."""
        for buf, offs, _ in self._located(None):
            yield extract(buf, offs)

    def __repr__(self) -> str:
        """Short description."""
        return f'<{type(self).__name__} {self.path}: {len(self.channels)} channels, {self.message_count} messages>'
