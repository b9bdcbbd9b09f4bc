"""Open an MCAP chunk without trusting what it claims: decompressed in bounded steps, stopped as
soon as it inflates past its declared size plus a margin (a decompression bomb: a 32 KB zstd
frame can inflate to 1 GB), then broken into its records.

mcap's own `breakup_chunk` decompresses the whole chunk in one call, sized by the frame's header,
so a chunk that claims 0 bytes and inflates to gigabytes takes all the memory first.
"""
from __future__ import annotations

import io
import struct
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
    try:
        return _records(buf.getvalue(), length)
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


# opcode, record length, then a message's channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")


def _records(data: bytes, length: int) -> list:
    """As mcap's breakup_chunk, over data already bounded. A whole message record is read in
    one unpack (most records are messages; mcap's reader reads each field on its own);
    anything else, and anything odd about a message, record by record as mcap reads it."""
    records = []
    head, head_len, message = _MESSAGE_HEAD.unpack_from, _MESSAGE_HEAD.size, Opcode.MESSAGE
    pos = 0
    while pos < length:
        if data[pos] == message and length - pos >= head_len:
            _, size, channel_id, sequence, log_time, publish_time = head(data, pos)
            if 22 <= size <= length - pos - 9:
                records.append(Message(channel_id=channel_id, log_time=log_time,
                                       data=data[pos + head_len:pos + 9 + size],
                                       publish_time=publish_time, sequence=sequence))
                pos += 9 + size
                continue
        pos = _one_record(data, pos, length, records)
    return records


def _one_record(data, base, length, records) -> int:
    """The record at `base` read field by field (mcap's own record readers); -> where the
    next one starts."""
    stream = ReadDataStream(io.BytesIO(data[base:length]))
    opcode = stream.read1()
    size = stream.read8()
    if opcode == 0:  # reserved, never a record: what inflated zeros look like
        raise ChunkError(f"byte {base + stream.count - 9} inside it is no record (opcode 0x00)")
    if size > length - (base + stream.count):
        raise ChunkError(f"a record inside the chunk claims {size} bytes, past the chunk's end")
    if opcode == Opcode.CHANNEL:
        records.append(Channel.read(stream))
    elif opcode == Opcode.MESSAGE:
        records.append(Message.read(stream, size))
    elif opcode == Opcode.SCHEMA:
        records.append(Schema.read(stream))
    else:
        stream.read(size)
    return base + stream.count
