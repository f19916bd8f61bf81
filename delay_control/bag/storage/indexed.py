"""Complete MCAP files, read through their summary: footer, then schemas, channels, statistics and indexes.

Nothing of the data section is read at open. A file whose summary is damaged, missing its chunk
indexes or channels, is not read this way: :func:`~.files.open_mcap` walks it instead.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, MetadataIndex, Schema, Statistics

from ..errors import CorruptBagError
from .chunks import FOOTER_LEN, has_footer, read_record
from .mcap_file import Block, McapFile, ScanReport
from .records import REC, scan_records

if TYPE_CHECKING:
    from typing import BinaryIO


class IndexedMcap(McapFile):
    """An MCAP file opened through its summary section (seeking, like ``mcap``'s ``SeekingReader``)."""

    @property
    def check_crcs(self) -> bool:
        """Only when asked: the summary vouches for the file."""
        return self.validate_crcs

    def _read_structure(self, f: BinaryIO) -> bool:
        """Read the summary; ``False`` if there is none usable."""
        size = self.size
        if not has_footer(f, size):
            return False
        f.seek(size - 8 - FOOTER_LEN + 9)
        summary_start, _, _ = struct.unpack('<QQI', f.read(20))
        if not 8 < summary_start < size - 8 - FOOTER_LEN:
            return False
        f.seek(summary_start)
        summary = f.read(size - 8 - FOOTER_LEN - summary_start)
        chunk_indexes: list[ChunkIndex] = []
        stats: Statistics | None = None
        try:
            _, others, _ = scan_records(summary)
            for op, pos, length in others:
                rec = read_record(op, summary[pos + 9 : pos + 9 + length])
                if isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                elif isinstance(rec, Statistics):
                    stats = rec
                elif isinstance(rec, ChunkIndex):
                    chunk_indexes.append(rec)
                elif isinstance(rec, MetadataIndex):
                    self._read_metadata(f, rec.offset)
        except Exception:  # noqa: BLE001 -- a damaged summary is no reason to give up: the scan reads the data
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

    def _read_metadata(self, f: BinaryIO, offset: int) -> None:
        f.seek(offset)
        op, length = REC.unpack(f.read(9))
        if op == Opcode.METADATA:
            meta = read_record(op, f.read(length))
            self.metadata.append((meta.name, dict(meta.metadata)))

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
