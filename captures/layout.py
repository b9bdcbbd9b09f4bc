"""The capture layout: how a session's bytes sit in an MCAP file (documented in the README).

- One channel per link and direction, topic `/tetra/<link>/<direction>`: `<link>` is `power`,
  `drive`, or `tcp/<n>` (the n-th client connection), `<direction>` is `host_to_board` /
  `board_to_host` (serial) or `client_to_module` / `module_to_client` (TCP). Channel metadata
  repeats both, so a reader need not parse topics.
- Message encoding `tetra.pieces.v1`, no schema: one message holds the reads of one direction
  over a short window (at most WINDOW_S), each read kept as a piece with its own arrival time.
  Grouping keeps messages large (the mcap reader costs ~3.5 us a message, whatever its size);
  the piece table keeps every read's timing. Layout, little-endian:
      u16 count, count x (u32 microseconds after the message's log_time, u32 length), payload
  The message's log_time is the first piece's arrival (ns since the epoch).
- A metadata record `tetra` names the board, profile, protocol revision and the source.
- Optional channel `/tetra/<link>/decoded` (JSON, with a JSON schema) for Foxglove: one message
  per decoded frame.
"""
from __future__ import annotations

import struct
from itertools import accumulate, repeat

ENCODING = "tetra.pieces.v1"
METADATA_NAME = "tetra"
WINDOW_S = 0.25            # longest span of one message; the recorder flushes at least this often
MAX_MESSAGE_BYTES = 65536
SERIAL_DIRECTIONS = ("host_to_board", "board_to_host")
TCP_DIRECTIONS = ("client_to_module", "module_to_client")
REQUEST_DIRECTIONS = {"host_to_board", "client_to_module"}

_COUNT = struct.Struct("<H")
_PIECE = struct.Struct("<II")
MAX_PIECES = 0xFFFF


class LayoutError(ValueError):
    """A message whose bytes do not follow tetra.pieces.v1."""


def topic(link: str, direction: str) -> str:
    return f"/tetra/{link}/{direction}"


def pack_pieces(t0_ns: int, pieces: list[tuple[int, bytes]]) -> bytes:
    """pieces: (arrival ns, bytes), in arrival order, all at or after t0_ns."""
    head = [_COUNT.pack(len(pieces))]
    for t, data in pieces:
        head.append(_PIECE.pack((t - t0_ns) // 1000, len(data)))
    return b"".join(head) + b"".join(d for _, d in pieces)


def unpack_pieces(t0_ns: int, data: bytes, tag=None) -> list[tuple]:
    """Inverse of pack_pieces: [(arrival ns, bytes)], or [(arrival ns, tag, bytes)] with a tag."""
    if len(data) < 2:
        raise LayoutError(f"{len(data)}-byte message: too short for a piece count")
    (count,) = _COUNT.unpack_from(data)
    pos = 2 + count * _PIECE.size
    if pos > len(data):
        raise LayoutError(f"piece table of {count} entries runs past the {len(data)}-byte message")
    # One pass in C for the table and the offsets, then one slice per piece: replay reads
    # every piece of a capture through here (a per-piece Python loop cost ~0.2x the plain loop)
    table = _PIECE.iter_unpack(data[2:pos])
    dts, lengths = zip(*table) if count else ((), ())
    ends = list(accumulate(lengths, initial=pos))
    if ends[-1] != len(data):
        _layout_error(data, pos, lengths)
    times = map(t0_ns.__add__, map((1000).__mul__, dts))
    if tag is None:
        return list(zip(times, map(data.__getitem__, map(slice, ends, ends[1:]))))
    return list(zip(times, repeat(tag), map(data.__getitem__, map(slice, ends, ends[1:]))))


def _layout_error(data, pos, lengths):
    """The first thing wrong with a message whose pieces do not add up to its length."""
    for length in lengths:
        end = pos + length
        if end > len(data):
            raise LayoutError(f"piece of {length} bytes at offset {pos} runs past the "
                              f"{len(data)}-byte message")
        pos = end
    raise LayoutError(f"{len(data) - pos} byte(s) after the last piece")
