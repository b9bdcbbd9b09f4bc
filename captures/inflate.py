"""Open an MCAP chunk without trusting what it claims: decompressed in bounded steps, stopped as
soon as it inflates past its declared size plus a margin (a decompression bomb: a 32 KB zstd
frame can inflate to 1 GB), then broken into its records.

mcap's own `breakup_chunk` decompresses the whole chunk in one call, sized by the frame's header,
so a chunk that claims 0 bytes and inflates to gigabytes takes all the memory first.
"""
from __future__ import annotations

import io
import zlib

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema

STEP = 1 << 20          # bytes decompressed per step
MARGIN = 64 * 1024      # what a chunk may inflate to beyond its claimed size before we stop


class ChunkError(ValueError):
    """A chunk that cannot be opened safely; the text names the chunk's byte offset."""


def chunk_records(chunk, offset: int, size_limit: int) -> list:
    """The records inside `chunk` (which starts at byte `offset` of the file), in file order."""
    claimed = chunk.uncompressed_size
    if claimed > size_limit:
        raise ChunkError(f"chunk at byte {offset} claims {claimed} bytes uncompressed, more than "
                         f"the {size_limit} a record may have (corrupt?)")
    buf = inflate(chunk.compression, chunk.data, claimed + MARGIN, offset, claimed)
    with buf.getbuffer() as view:
        length = len(view)
        if chunk.uncompressed_crc != 0 and zlib.crc32(view) != chunk.uncompressed_crc:
            raise ChunkError(f"chunk at byte {offset}: the CRC of its records does not match "
                             f"(corrupt?)")
    buf.seek(0)
    try:
        return _records(ReadDataStream(buf), length)
    except ChunkError as exc:
        raise ChunkError(f"chunk at byte {offset}: {exc}") from None


def inflate(compression: str, data: bytes, limit: int, offset: int = 0, claimed: int = 0):
    """-> a BytesIO of the decompressed `data`; ChunkError as soon as it passes `limit` bytes."""
    out = io.BytesIO()  # grown in place: no second copy of a large chunk at the end
    if compression == "":
        out.write(data)
        return out
    if compression == "zstd":
        pieces = _zstd(data)
    elif compression == "lz4":
        pieces = _lz4(data)
    else:
        raise ChunkError(f"chunk at byte {offset}: unknown compression {compression[:40]!r}")
    try:
        for piece in pieces:
            out.write(piece)
            if out.tell() > limit:
                raise ChunkError(f"chunk at byte {offset} claims {claimed} bytes uncompressed but "
                                 f"inflates past {limit} (a decompression bomb?); not read further")
    except ChunkError:
        raise
    except Exception as exc:  # noqa: BLE001  (zstd and lz4 raise their own types, or RuntimeError)
        raise ChunkError(f"chunk at byte {offset}: does not decompress as {compression}: "
                         f"{exc}") from None
    return out


def _zstd(data):
    import zstandard
    reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
    while True:
        piece = reader.read(STEP)
        if not piece:
            return
        yield piece


def _lz4(data):
    import lz4.frame
    d = lz4.frame.LZ4FrameDecompressor()
    piece = d.decompress(data, max_length=STEP)
    yield piece
    while not d.eof:
        if d.needs_input:  # the frame ends before its end mark: truncated
            raise ValueError("the lz4 frame is cut short")
        yield d.decompress(b"", max_length=STEP)


def _records(stream, length):
    # as mcap's breakup_chunk, over data already bounded
    records = []
    while stream.count < length:
        opcode = stream.read1()
        size = stream.read8()
        if opcode == 0:  # reserved, never a record: what inflated zeros look like
            raise ChunkError(f"byte {stream.count - 9} inside it is no record (opcode 0x00)")
        if size > length - stream.count:
            raise ChunkError(f"a record inside the chunk claims {size} bytes, past the chunk's end")
        if opcode == Opcode.CHANNEL:
            records.append(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            records.append(Message.read(stream, size))
        elif opcode == Opcode.SCHEMA:
            records.append(Schema.read(stream))
        else:
            stream.read(size)
    return records
