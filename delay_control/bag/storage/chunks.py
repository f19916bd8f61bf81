"""Chunk bodies and single records of an MCAP file, decoded with the ``mcap`` library's record classes."""

from __future__ import annotations

import struct
import zlib
from io import BytesIO
from typing import TYPE_CHECKING, Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Header, Metadata, MetadataIndex, Schema, Statistics

from ..errors import CorruptBagError, UnsupportedBagError
from .records import REC

if TYPE_CHECKING:
    from typing import BinaryIO

MAGIC = b'\x89MCAP0\r\n'
FOOTER_LEN = 9 + 20
OP_NAMES = {int(op): op.name.lower() for op in Opcode}
_READERS = {
    Opcode.HEADER: Header.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.METADATA: Metadata.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
}


def read_record(op: int, body: bytes) -> Any:
    """The ``mcap`` record object of a record body, or ``None`` for an opcode not parsed here."""
    reader = _READERS.get(op)
    return reader(ReadDataStream(BytesIO(body))) if reader else None


def has_footer(f: BinaryIO, size: int) -> bool:
    """Whether the file of ``size`` bytes ends in a footer record and the magic."""
    if size < 8 + FOOTER_LEN + 8:
        return False
    f.seek(size - 8 - FOOTER_LEN)
    tail = f.read(FOOTER_LEN + 8)
    return tail[-8:] == MAGIC and REC.unpack_from(tail) == (Opcode.FOOTER, 20)


def _decompressor(compression: str) -> Any:
    if compression == 'zstd':
        import zstandard  # noqa: PLC0415 -- loaded on the first zstd chunk only

        dctx = zstandard.ZstdDecompressor()
        return lambda data, size: dctx.decompress(data, max_output_size=size)
    if compression == 'lz4':
        import lz4.frame  # noqa: PLC0415 -- lz4 is optional: only files with lz4 chunks need it

        return lambda data, _size: lz4.frame.decompress(data)
    if compression == '':
        return lambda data, _size: data
    msg = f'unsupported MCAP chunk compression {compression!r}'
    raise UnsupportedBagError(msg)


def unpack_chunk(body: bytes | memoryview, pos: int, *, check: bool = True) -> tuple[bytes, str, int, int]:
    """Decompress the body of the chunk record at file offset ``pos``.

    Returns:
        The records it holds, its compression, and its message start and end times.

    Raises:
        CorruptBagError: Damaged header, short data, failed decompression or (with ``check``) CRC.
        UnsupportedBagError: A compression this reader does not know.
    """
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
