"""Read a capture in file order, streaming (the mcap StreamReader: nothing is loaded whole).

A truncated or corrupt file is read as far as it goes: `read_capture` yields what it could and
then one `Stopped` saying at which byte and why. Only mcap's own errors and the layout's are
caught; anything else is a bug of ours and should surface.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import NamedTuple

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader

from . import layout
from .inflate import chunk_records

try:
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    ZstdError = McapError

# What mcap's reader raises on a cut or corrupt file: its own errors, short reads (struct, EOF),
# bad CRCs and bad strings (ValueError), chunks that do not decompress (zstd; lz4 raises
# RuntimeError), lengths that ask for absurd memory.
READ_ERRORS = (McapError, struct.error, EOFError, ValueError, OSError, MemoryError, ZstdError,
               RuntimeError, IndexError, OverflowError)


class CaptureError(Exception):
    """The file cannot be read as a capture at all (missing, not MCAP)."""


@dataclass
class Meta:
    values: dict


@dataclass
class Pieces:
    link: str
    direction: str
    pieces: list  # [(arrival ns, is_answer, bytes)]: is_answer False for host/client bytes
    log_time: int
    nbytes: int = 0   # the pieces' bytes together (the message less its piece table)


class Block(NamedTuple):
    """One message's pieces left whole: the piece table and the bytes, cut later, many
    messages at once (replay's fast path, captures/columns.py). Read with blocks=True.
    A tuple: one is made per message read."""
    link: str
    direction: str
    is_answer: bool
    log_time: int
    count: int
    table: bytes     # count x (u32 microseconds after log_time, u32 length), little-endian
    data: bytes      # the pieces' bytes, back to back
    first: int       # the first and the last piece's arrival (ns)
    last: int

    @property
    def nbytes(self):
        return len(self.data)

    @property
    def pieces(self) -> list:
        """[(arrival ns, is_answer, bytes)] as Pieces holds them."""
        return layout.unpack_pieces(self.log_time, struct.pack("<H", self.count) + self.table
                                    + self.data, self.is_answer)


_new_block = tuple.__new__


class _CaptureStreamReader(StreamReader):
    """mcap's StreamReader, but a message index record is stepped over unparsed: replay never
    uses one, and mcap reads its entries field by field, two Python calls per message of the
    file (~10 % of a replay's reading). Its bytes are still read, so the data section's CRC and
    a length that runs past the file are checked as before."""

    def _read_record(self, opcode, length):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


# a block's times must fit numpy's int64 whatever its pieces' offsets (u32 microseconds): a log
# time near 2**64 is read as Pieces instead
_INT64_SAFE = (1 << 63) - (1 << 32) * 1000


@dataclass
class Stopped:
    offset: int
    reason: str


def read_capture(path, record_size_limit=64 * 1024 * 1024, blocks=False):
    """Yields Meta, Pieces (Block, with blocks=True, where its times fit an int64) and at the
    end of a broken file a Stopped."""
    if hasattr(path, "read"):  # an open binary file (the coverage-guided harness)
        f, path = path, getattr(path, "name", "<stream>")
    else:
        try:
            f = open(path, "rb")
        except OSError as exc:
            raise CaptureError(f"{path}: {exc.strerror}") from None
    with f:
        reader = _CaptureStreamReader(f, record_size_limit=record_size_limit,
                                      validate_crcs=True, emit_chunks=True)
        channels: dict[int, Channel] = {}
        seen_any = False
        records = reader.records
        inner: list = []
        while True:
            try:
                if inner:
                    rec = inner.pop()
                else:
                    rec = next(records)
                    if isinstance(rec, Chunk):
                        # Broken up here, not in mcap: neither a corrupt size nor a chunk that
                        # inflates past what it claims may allocate gigabytes.
                        inner = chunk_records(rec, _chunk_start(f, rec), record_size_limit)[::-1]
                        continue
            except StopIteration:
                return
            except READ_ERRORS as exc:
                offset = f.tell()
                if not seen_any and offset <= 8:
                    raise CaptureError(f"{path}: not an MCAP file: {_what_it_is(path)}") from None
                yield Stopped(offset, _reason(exc))
                return
            seen_any = True
            item = _take(rec, channels, f, blocks)
            if item is not None:
                yield item
                if isinstance(item, Stopped):
                    return


def _take(rec, channels: dict, f, blocks=False):
    """What one record says: Pieces (or Block), Meta, Stopped (a message breaking the layout)
    or None; a channel record is noted in `channels`."""
    if isinstance(rec, Message):
        return _as_block(rec, channels, f) if blocks else _as_pieces(rec, channels, f)
    if isinstance(rec, Channel):
        channels[rec.id] = rec
    elif isinstance(rec, Metadata) and rec.name == layout.METADATA_NAME:
        return Meta(dict(rec.metadata))
    return None


def _as_pieces(rec: Message, channels: dict, f):
    """A message of ours as Pieces, Stopped if its bytes break the layout, None if not ours."""
    ch = channels.get(rec.channel_id)
    if ch is None or ch.message_encoding != layout.ENCODING:
        return None  # the decoded channel, or someone else's
    try:
        direction = ch.metadata.get("direction", "")
        pieces = layout.unpack_pieces(rec.log_time, rec.data,
                                      direction not in layout.REQUEST_DIRECTIONS)
    except layout.LayoutError as exc:
        return Stopped(f.tell(), f"message {rec.sequence} on {ch.topic}: {exc}")
    return Pieces(ch.metadata.get("link", ""), direction, pieces, rec.log_time,
                  len(rec.data) - 2 - 8 * len(pieces))


def _as_block(rec: Message, channels: dict, f):
    """A message of ours as a Block (Pieces where its times do not fit an int64), Stopped if
    its bytes break the layout, None if not ours."""
    ch = channels.get(rec.channel_id)
    if ch is None or ch.message_encoding != layout.ENCODING:
        return None
    data = rec.data
    try:
        count, pos, table = layout.piece_table(data)
    except layout.LayoutError as exc:
        return Stopped(f.tell(), f"message {rec.sequence} on {ch.topic}: {exc}")
    t0 = rec.log_time
    if t0 >= _INT64_SAFE:
        return _as_pieces(rec, channels, f)
    meta = ch.metadata
    direction = meta.get("direction", "")
    if count:
        first, last = t0 + table[0] * 1000, t0 + table[-2] * 1000
    else:
        first = last = t0
    return _new_block(Block, (meta.get("link", ""), direction, direction not in _REQUESTS, t0, count,
                              data[2:pos], data[pos:], first, last))


_REQUESTS = layout.REQUEST_DIRECTIONS


@dataclass
class ChunkEnd:
    """Said after the messages of each chunk `read_chunks` read: how many messages it held
    (every channel's: what the summary's statistics count)."""
    index: int
    messages: int


def read_chunks(path, chunks, channels: dict, record_size_limit=64 * 1024 * 1024):
    """The Pieces of some chunks only, each (index, file offset) found in the summary's chunk
    index; `channels` is the summary's (a chunk need not repeat a channel it uses). Yields
    Pieces and a ChunkEnd per chunk, then stops; or a Stopped where the file breaks."""
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise CaptureError(f"{path}: {exc.strerror}") from None
    channels = dict(channels)
    with f:
        for index, offset in chunks:
            try:
                f.seek(offset)
                rec = next(StreamReader(f, skip_magic=True, record_size_limit=record_size_limit,
                                        validate_crcs=True, emit_chunks=True).records)
                if not isinstance(rec, Chunk):
                    raise ValueError(f"the summary's chunk index points at byte {offset}, "
                                     f"where a {type(rec).__name__} record is")
                records = chunk_records(rec, offset, record_size_limit)
            except (StopIteration, *READ_ERRORS) as exc:
                yield Stopped(offset, _reason(exc) if not isinstance(exc, StopIteration)
                              else f"no record at byte {offset}")
                return
            for r in records:
                item = _take(r, channels, f)
                if item is not None:
                    yield item
                    if isinstance(item, Stopped):
                        return
            yield ChunkEnd(index, sum(isinstance(r, Message) for r in records))


def _chunk_start(f, chunk):
    """The file offset of the chunk record just read (the reader stands at its end)."""
    body = 8 + 8 + 8 + 4 + 4 + len(chunk.compression.encode()) + 8 + len(chunk.data)
    return f.tell() - 9 - body


def _what_it_is(path) -> str:
    """What a file that is no capture starts with, in words."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError:
        head = b""
    if not head:
        return "it is empty"
    if head.startswith(b"\x89MCAP"):
        return "its header is damaged"
    shown = head[:12].decode("ascii", "replace") if all(32 <= b < 127 or b in (9, 10, 13) for b in head) else head[:8].hex(" ")
    return f"it starts with {shown!r}, a capture starts with the bytes 89 4d 43 41 50 (\"\\x89MCAP\")"


def _reason(exc):
    text = str(exc) or type(exc).__name__
    if isinstance(exc, (EOFError, struct.error)) or "EndOfFile" in type(exc).__name__:
        return f"the file ends inside a record (truncated?): {text}"
    return text
