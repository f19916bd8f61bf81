"""Low-level MCAP access: summary or streaming scan, and batched message extraction.

Two ways into a file:

* **Indexed** (complete files): footer -> summary section (schemas, channels,
  statistics, chunk and metadata indexes).  Chunks without a wanted channel
  are skipped; inside a chunk, the Message Index records locate the wanted
  messages without walking the chunk.
* **Streaming** (files cut short, e.g. by SIGKILL: no summary, no footer): the
  data section is walked record by record.  The walk stops cleanly at the
  first record that is incomplete (its announced length runs past the end of
  the file), has an invalid opcode, or is a chunk that fails to decompress or
  to match its CRC; everything before it is used and :class:`ScanReport`
  says how much that was.

Messages are returned per chunk as :class:`MessageBatch` (numpy arrays), not
as one Python object per message.  Record parsing of everything but messages
uses the ``mcap`` library's record classes.  The walk itself is not the
library's ``StreamReader``, which ends a cut file with an exception
(``EndOfFile``, a decompression error, ...) and does not tell where records
lie: here every record's announced length is checked against the file size
before it is read, and the offset of each intact chunk is kept, so later
reads of one topic decompress only the chunks that hold it.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Header, Metadata, MetadataIndex, Schema, Statistics

from .errors import CorruptBagError, NotABagError, UnsupportedBagError
from .records import MSG_HEADER, REC, MessageBatch, extract, gather_uint, scan_records

if TYPE_CHECKING:
    from collections.abc import Collection, Iterator

MAGIC = b'\x89MCAP0\r\n'
_FOOTER_LEN = 9 + 20
_OP_NAMES = {int(op): op.name.lower() for op in Opcode}


def _decompressor(compression: str) -> Any:
    if compression == 'zstd':
        import zstandard

        dctx = zstandard.ZstdDecompressor()
        return lambda data, size: dctx.decompress(data, max_output_size=size)
    if compression == 'lz4':
        import lz4.frame

        return lambda data, size: lz4.frame.decompress(data)
    if compression == '':
        return lambda data, size: data
    msg = f'unsupported MCAP chunk compression {compression!r}'
    raise UnsupportedBagError(msg)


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
        """Plain-dict form (for JSON and :func:`delay_control.bag.info.bag_info`)."""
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


def _record(op: int, body: bytes) -> Any:
    stream = ReadDataStream(BytesIO(body))
    reader = {
        Opcode.HEADER: Header.read,
        Opcode.SCHEMA: Schema.read,
        Opcode.CHANNEL: Channel.read,
        Opcode.METADATA: Metadata.read,
        Opcode.STATISTICS: Statistics.read,
        Opcode.CHUNK_INDEX: ChunkIndex.read,
        Opcode.METADATA_INDEX: MetadataIndex.read,
    }.get(op)
    return reader(stream) if reader else None


@dataclass
class McapFile:
    """Contents of one MCAP file, opened through its summary or by a streaming scan.

    Use :meth:`open`; then :meth:`batches` yields the messages of chosen channels.
    """

    path: Path
    size: int = 0
    profile: str = ''
    library: str = ''
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    blocks: list[Block] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    compressions: set[str] = field(default_factory=set)
    report: ScanReport | None = None
    validate_crcs: bool = False
    _identity: tuple[int, int] = (0, 0)

    @classmethod
    def open(cls, path: str | Path, *, force_scan: bool = False, validate_crcs: bool = False) -> McapFile:
        """Read the file's structure (not its messages).

        Args:
            path: MCAP file.
            force_scan: Ignore the summary and walk the data section.
            validate_crcs: Check chunk CRCs when reading a complete file too (a
                streaming scan always checks them: they find where damage starts).

        Raises:
            NotABagError: Not an MCAP file.
        """
        self = cls(Path(path))
        self.validate_crcs = validate_crcs
        stat = self.path.stat()
        self.size, self._identity = stat.st_size, (stat.st_dev, stat.st_ino)
        with self.path.open('rb') as f:
            magic = f.read(8)
            if magic != MAGIC:
                if not MAGIC.startswith(magic):
                    msg = f'{self.path} is not an MCAP file (bad magic)'
                    raise NotABagError(msg)
                # Killed before even the magic was written out: an empty, truncated file.
                self.report = ScanReport(True, 'file ends inside the MCAP magic', 0, self.size, 0, None, 0, False)
                return self
            self._read_header(f)
            if force_scan or not self._open_indexed(f):
                self._reset()
                self._read_header(f)
                self._scan(f)
        return self

    @property
    def message_count(self) -> int:
        """Messages in the readable part of the file."""
        return sum(self.counts.values())

    # -- structure --------------------------------------------------------------

    def _reset(self) -> None:
        self.schemas, self.channels, self.metadata, self.blocks = {}, {}, [], []
        self.counts, self.compressions = {}, set()

    def _read_header(self, f: BinaryIO) -> None:
        f.seek(8)
        head = f.read(9)
        if len(head) == 9:
            op, length = REC.unpack(head)
            if op == Opcode.HEADER and 8 + 9 + length <= self.size:
                header = _record(op, f.read(length))
                self.profile, self.library = header.profile, header.library

    def _open_indexed(self, f: BinaryIO) -> bool:
        size = self.size
        if not self._has_footer(f):
            return False
        f.seek(size - 8 - _FOOTER_LEN + 9)
        summary_start, _, _ = struct.unpack('<QQI', f.read(20))
        if not 8 < summary_start < size - 8 - _FOOTER_LEN:
            return False
        f.seek(summary_start)
        summary = f.read(size - 8 - _FOOTER_LEN - summary_start)
        chunk_indexes: list[ChunkIndex] = []
        stats: Statistics | None = None
        try:
            _, others, _ = scan_records(summary)
            for op, pos, length in others:
                rec = _record(op, summary[pos + 9 : pos + 9 + length])
                if isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                elif isinstance(rec, Statistics):
                    stats = rec
                elif isinstance(rec, ChunkIndex):
                    chunk_indexes.append(rec)
                elif isinstance(rec, MetadataIndex):
                    f.seek(rec.offset)
                    op2, length2 = REC.unpack(f.read(9))
                    if op2 == Opcode.METADATA:
                        meta = _record(op2, f.read(length2))
                        self.metadata.append((meta.name, dict(meta.metadata)))
        except Exception:  # noqa: BLE001
            # A damaged summary is no reason to give up: the scan reads the data section.
            return False
        if not chunk_indexes and (stats is None or stats.message_count):
            return False  # unchunked file (or no index): only a scan finds the messages
        for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
            end = ci.chunk_start_offset + ci.chunk_length
            self.blocks.append(
                Block(
                    offset=ci.chunk_start_offset,
                    length=ci.chunk_length,
                    compression=ci.compression,
                    start_ns=ci.message_start_time,
                    end_ns=ci.message_end_time,
                    index_region=(end, ci.message_index_length),
                    index_offsets=dict(ci.message_index_offsets) if ci.message_index_length else None,
                )
            )
            self.compressions.add(ci.compression)
        if stats is not None:
            self.counts = {int(c): int(n) for c, n in stats.channel_message_counts.items() if n}
            self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        if stats is None or (stats.message_count and not self.counts):
            try:
                self._counts_from_indexes(f)
            except (CorruptBagError, struct.error):
                return False
        if set(self.counts) - set(self.channels):
            return False  # channels not repeated in the summary: they are in the data section
        messages = self.message_count
        last = self.end_ns if messages else None
        self.report = ScanReport(False, '', size, size, messages, last, len(self.blocks), True)
        return True

    def _counts_from_indexes(self, f: BinaryIO) -> None:
        counts: dict[int, int] = {}
        for block in self.blocks:
            if block.index_offsets is None:
                msg = f'{self.path}: chunk at {block.offset} has no message index; cannot count without a scan'
                raise CorruptBagError(msg)
            for cid, off in block.index_offsets.items():
                f.seek(off + 11)
                (nbytes,) = struct.unpack('<I', f.read(4))
                counts[cid] = counts.get(cid, 0) + nbytes // 16
        self.counts = {c: n for c, n in counts.items() if n}
        if self.blocks:
            self.start_ns = min(b.start_ns for b in self.blocks)
            self.end_ns = max(b.end_ns for b in self.blocks)

    def _scan(self, f: BinaryIO) -> None:
        size, pos = self.size, 8
        reason, complete = '', False
        last_chunk: Block | None = None
        index_counts: dict[int, int] = {}
        raw: Block | None = None
        start, end = 2**63 - 1, -1
        f.seek(pos)
        while True:
            head = f.read(9)
            if len(head) < 9:
                reason = 'file ends without footer' if not head else f'incomplete record header at offset {pos}'
                break
            op, length = REC.unpack(head)
            name = _OP_NAMES.get(op, f'opcode {op:#x}')
            if op == 0 or 0x10 <= op < 0x80:
                reason = f'invalid record opcode {op:#x} at offset {pos}'
                break
            stop = pos + 9 + length
            if stop > size:
                present = size - pos - 9
                reason = f'incomplete {name} record at offset {pos} ({length} bytes announced, {present} present)'
                break
            if op != Opcode.MESSAGE_INDEX and last_chunk is not None:
                self._check_index(last_chunk, index_counts)
                last_chunk = None
            if op == Opcode.CHUNK:
                try:
                    block = self._scan_chunk(pos, f.read(length))
                except Exception as exc:  # noqa: BLE001 - any damage ends the readable part
                    reason = f'damaged chunk at offset {pos}: {exc}'
                    break
                self.blocks.append(block)
                last_chunk, index_counts, raw = block, {}, None
                if block.counts:
                    start, end = min(start, block.start_ns), max(end, block.end_ns)
            elif op == Opcode.MESSAGE_INDEX:
                body = f.read(length)
                if last_chunk is not None and length >= 6:
                    cid, nbytes = struct.unpack_from('<HI', body)
                    if last_chunk.index_offsets is None:
                        last_chunk.index_offsets = {}
                        last_chunk.index_region = (pos, 0)
                    last_chunk.index_offsets[cid] = pos
                    last_chunk.index_region = (last_chunk.index_region[0], stop - last_chunk.index_region[0])
                    index_counts[cid] = nbytes // 16
            elif op == Opcode.MESSAGE:
                if length < 22:
                    reason = f'damaged message record at offset {pos}'
                    break
                body = f.read(length)
                cid, _, log_time = struct.unpack_from('<HIQ', body)
                if raw is None or raw.offset + raw.length != pos:
                    raw = Block(pos, 0, None, log_time, log_time, counts={})
                    self.blocks.append(raw)
                raw.length = stop - raw.offset
                raw.start_ns, raw.end_ns = min(raw.start_ns, log_time), max(raw.end_ns, log_time)
                assert raw.counts is not None
                raw.counts[cid] = raw.counts.get(cid, 0) + 1
                self.counts[cid] = self.counts.get(cid, 0) + 1
                start, end = min(start, log_time), max(end, log_time)
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                try:
                    self._register(_record(op, f.read(length)))
                except Exception as exc:  # noqa: BLE001 - a garbled record ends the readable part
                    reason = f'damaged {name} record at offset {pos}: {exc!r}'
                    break
                raw = None
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                # All data is read; the file is complete if it also ends in footer + magic.
                pos = stop
                complete = op == Opcode.FOOTER or self._has_footer(f)
                if not complete:
                    reason = 'data section complete, but summary/footer cut short'
                break
            else:
                f.seek(stop)
                raw = None
            pos = stop
        if last_chunk is not None:
            self._check_index(last_chunk, index_counts)
        messages = self.message_count
        if messages:
            self.start_ns, self.end_ns = start, end
        self.report = ScanReport(
            truncated=not complete,
            reason='' if complete else reason,
            bytes_valid=size if complete else min(pos, size),
            file_size=size,
            messages=messages,
            last_log_time_ns=end if messages else None,
            chunks=sum(1 for b in self.blocks if b.compression is not None),
            indexed=False,
        )

    def _has_footer(self, f: BinaryIO) -> bool:
        if self.size < 8 + _FOOTER_LEN + 8:
            return False
        f.seek(self.size - 8 - _FOOTER_LEN)
        tail = f.read(_FOOTER_LEN + 8)
        return tail[-8:] == MAGIC and REC.unpack_from(tail) == (Opcode.FOOTER, 20)

    def _check_index(self, block: Block, index_counts: dict[int, int]) -> None:
        # Trust a chunk's message indexes only if they cover exactly what the scan counted.
        wanted = {c: n for c, n in (block.counts or {}).items() if n}
        have = {c: n for c, n in index_counts.items() if n}
        if wanted != have:
            block.index_offsets, block.index_region = None, (0, 0)

    def _register(self, rec: Any) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata.append((rec.name, dict(rec.metadata)))

    def _scan_chunk(self, pos: int, body: bytes) -> Block:
        data, compression, start_ns, end_ns = self._unpack_chunk(body, pos)
        messages, others, stop = scan_records(data)
        if stop != len(data):
            msg = f'records end at {stop} of {len(data)} bytes'
            raise CorruptBagError(msg)
        for op, rpos, length in others:
            if op in (Opcode.SCHEMA, Opcode.CHANNEL):
                self._register(_record(op, data[rpos + 9 : rpos + 9 + length]))
        counts: dict[int, int] = {}
        if messages:
            buf = np.frombuffer(data, dtype=np.uint8)
            cids, n = np.unique(gather_uint(buf, np.asarray(messages, dtype=np.int64) + 9, 2, '<u2'), return_counts=True)
            counts = {int(c): int(k) for c, k in zip(cids, n)}
            for c, k in counts.items():
                self.counts[c] = self.counts.get(c, 0) + k
        self.compressions.add(compression)
        return Block(pos, 9 + len(body), compression, start_ns, end_ns, counts=counts)

    def _unpack_chunk(self, body: bytes | memoryview, pos: int, *, check: bool = True) -> tuple[bytes, str, int, int]:
        try:
            start_ns, end_ns, usize, crc, clen = struct.unpack_from('<QQQII', body)
            compression = bytes(body[32 : 32 + clen]).decode()
            (dlen,) = struct.unpack_from('<Q', body, 32 + clen)
        except (struct.error, UnicodeDecodeError) as exc:
            msg = f'chunk at offset {pos} has a damaged header: {exc}'
            raise CorruptBagError(msg) from None
        begin = 40 + clen
        if begin + dlen > len(body):
            msg = f'chunk at offset {pos} announces {dlen} data bytes, holds {len(body) - begin}'
            raise CorruptBagError(msg)
        try:
            data = _decompressor(compression)(body[begin : begin + dlen], usize)
        except UnsupportedBagError:
            raise
        except Exception as exc:
            msg = f'chunk at offset {pos} does not decompress ({compression}): {exc}'
            raise CorruptBagError(msg) from exc
        if len(data) != usize:
            msg = f'chunk at offset {pos} decompressed to {len(data)} bytes, expected {usize}'
            raise CorruptBagError(msg)
        if check and crc and zlib.crc32(data) != crc:
            msg = f'chunk at offset {pos} fails its CRC check'
            raise CorruptBagError(msg)
        return bytes(data), compression, start_ns, end_ns

    # -- messages ---------------------------------------------------------------

    def _load(self, f: BinaryIO, block: Block) -> bytes:
        f.seek(block.offset)
        body = f.read(block.length)
        if len(body) != block.length:
            msg = f'{self.path}: block at offset {block.offset} is cut short'
            raise CorruptBagError(msg)
        if block.compression is None:
            return body
        check = self.validate_crcs or self.report is None or not self.report.indexed
        return self._unpack_chunk(memoryview(body)[9:], block.offset, check=check)[0]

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
