"""Hostile files as an attacker makes them, for the tests and bench/hostile_figures.py."""
from __future__ import annotations

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Chunk, DataEnd, Footer, Header, Metadata

MAGIC = b"\x89MCAP0\r\n"


def zstd_bomb(inflated: int, content_size: bool = True) -> bytes:
    """A zstd frame of zeros: 1 GiB comes to about 32 KB. With content_size the frame's header
    declares the true size, which is what makes a one-shot decompressor allocate it all."""
    c = zstandard.ZstdCompressor(level=1).compressobj(size=inflated if content_size else -1)
    block = b"\0" * (1 << 20)
    out, left = [], inflated
    while left:
        n = min(left, len(block))
        out.append(c.compress(block[:n]))
        left -= n
    out.append(c.flush())
    return b"".join(out)


def bomb_capture(path, claimed: int = 0, inflated: int = 1 << 30) -> int:
    """A capture whose one chunk claims `claimed` bytes uncompressed and inflates to `inflated`.
    Returns the chunk's byte offset."""
    b = RecordBuilder()
    Header(profile="tetra", library="attacker").write(b)
    Metadata(name="tetra", metadata={"board": "power", "profile": "default",
                                     "revision": "manual", "layout": "tetra.pieces.v1"}).write(b)
    offset = len(MAGIC) + b.count
    Chunk(compression="zstd", data=zstd_bomb(inflated), message_start_time=0, message_end_time=0,
          uncompressed_crc=0, uncompressed_size=claimed).write(b)
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    with open(path, "wb") as fh:
        fh.write(MAGIC + b.end() + MAGIC)
    return offset


