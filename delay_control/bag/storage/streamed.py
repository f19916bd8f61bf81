"""MCAP files cut short (e.g. a recorder killed by SIGKILL: no summary, no footer), read by walking them.

The data section is walked record by record, like ``mcap``'s ``NonSeekingReader``, but not with the
library's ``StreamReader``, which ends a cut file with an exception and does not tell where records lie.
Every record's announced length is checked against the file size before it is read; the walk stops
cleanly at the first record that is incomplete, has an invalid opcode, or is a chunk that fails to
decompress or to match its CRC. Everything before it is used, :class:`~.mcap_file.ScanReport` says how
much that was, and the offset of each intact chunk is kept, so later reads of one topic decompress
only the chunks that hold it.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata, Schema

from ..errors import CorruptBagError
from .chunks import OP_NAMES, has_footer, read_record, unpack_chunk
from .mcap_file import Block, McapFile, ScanReport
from .records import REC, gather_uint, scan_records

if TYPE_CHECKING:
    from typing import BinaryIO


class StreamedMcap(McapFile):
    """An MCAP file opened by walking its data section (non-seeking, like ``mcap``'s ``NonSeekingReader``)."""

    @property
    def check_crcs(self) -> bool:
        """Always: a CRC finds where damage starts."""
        return True

    def cut_in_magic(self) -> StreamedMcap:
        """Describe a file killed before even its magic was written out: empty, truncated."""
        self.report = ScanReport(True, 'file ends inside the MCAP magic', 0, self.size, 0, None, 0, False)
        return self

    def _read_structure(self, f: BinaryIO) -> bool:
        """Walk the data section up to its end or its first damaged record; always ``True``."""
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
            name = OP_NAMES.get(op, f'opcode {op:#x}')
            if op == 0 or 0x10 <= op < 0x80:
                reason = f'invalid record opcode {op:#x} at offset {pos}'
                break
            stop = pos + 9 + length
            if stop > size:
                present = size - pos - 9
                reason = f'incomplete {name} record at offset {pos} ({length} bytes announced, {present} present)'
                break
            if op != Opcode.MESSAGE_INDEX and last_chunk is not None:
                _check_index(last_chunk, index_counts)
                last_chunk = None
            if op == Opcode.CHUNK:
                try:
                    block = self._scan_chunk(pos, f.read(length))
                except Exception as exc:  # noqa: BLE001 -- any damage ends the readable part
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
                    self._register(read_record(op, f.read(length)))
                except Exception as exc:  # noqa: BLE001 -- a garbled record ends the readable part
                    reason = f'damaged {name} record at offset {pos}: {exc!r}'
                    break
                raw = None
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                # All data is read; the file is complete if it also ends in footer + magic.
                pos = stop
                complete = op == Opcode.FOOTER or has_footer(f, size)
                if not complete:
                    reason = 'data section complete, but summary/footer cut short'
                break
            else:
                f.seek(stop)
                raw = None
            pos = stop
        if last_chunk is not None:
            _check_index(last_chunk, index_counts)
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
        return True

    def _register(self, rec: Any) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata.append((rec.name, dict(rec.metadata)))

    def _scan_chunk(self, pos: int, body: bytes) -> Block:
        data, compression, start_ns, end_ns = unpack_chunk(body, pos)
        messages, others, stop = scan_records(data)
        if stop != len(data):
            msg = f'records end at {stop} of {len(data)} bytes'
            raise CorruptBagError(msg)
        for op, rpos, length in others:
            if op in (Opcode.SCHEMA, Opcode.CHANNEL):
                self._register(read_record(op, data[rpos + 9 : rpos + 9 + length]))
        counts: dict[int, int] = {}
        if messages:
            buf = np.frombuffer(data, dtype=np.uint8)
            channel_ids = gather_uint(buf, np.asarray(messages, dtype=np.int64) + 9, 2, '<u2')
            cids, n = np.unique(channel_ids, return_counts=True)
            counts = {int(c): int(k) for c, k in zip(cids, n)}
            for c, k in counts.items():
                self.counts[c] = self.counts.get(c, 0) + k
        self.compressions.add(compression)
        return Block(pos, 9 + len(body), compression, start_ns, end_ns, counts=counts)


def _check_index(block: Block, index_counts: dict[int, int]) -> None:
    # Trust a chunk's message indexes only if they cover exactly what the scan counted.
    wanted = {c: n for c, n in (block.counts or {}).items() if n}
    have = {c: n for c, n in index_counts.items() if n}
    if wanted != have:
        block.index_offsets, block.index_region = None, (0, 0)
