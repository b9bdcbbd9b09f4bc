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
    # The bounds are checked once, after the loop: offsets only grow, so a piece that runs
    # past the message leaves pos past its end (then _layout_error says which)
    out = []
    append = out.append
    if tag is None:
        for dt_us, length in _PIECE.iter_unpack(data[2:pos]):
            end = pos + length
            append((t0_ns + dt_us * 1000, data[pos:end]))
            pos = end
    else:
        for dt_us, length in _PIECE.iter_unpack(data[2:pos]):
            end = pos + length
            append((t0_ns + dt_us * 1000, tag, data[pos:end]))
            pos = end
    if pos != len(data):
        _layout_error(data, 2 + count * _PIECE.size, [length for _, length in
                                                      _PIECE.iter_unpack(data[2:2 + count * _PIECE.size])])
    return out


def piece_table(data: bytes) -> tuple:
    """The piece table of a message, checked as unpack_pieces checks it (the same errors):
    -> (count, payload offset, (dt_us, length, dt_us, length, ...)). For a reader that takes
    the pieces' bytes as one block and cuts them later, all at once."""
    n = len(data)
    if n < 2:
        raise LayoutError(f"{n}-byte message: too short for a piece count")
    count = data[0] | (data[1] << 8)
    pos = 2 + 8 * count
    if pos > n:
        raise LayoutError(f"piece table of {count} entries runs past the {n}-byte message")
    table = _table_struct(count).unpack_from(data, 2)
    if pos + sum(table[1::2]) != n:
        _layout_error(data, pos, table[1::2])
    return count, pos, table


_TABLES: dict = {}


def _table_struct(count) -> struct.Struct:
    s = _TABLES.get(count)
    if s is None:
        s = _TABLES[count] = struct.Struct(f"<{2 * count}I")
    return s


def _layout_error(data, pos, lengths):
    """The first thing wrong with a message whose pieces do not add up to its length."""
    for length in lengths:
        end = pos + length
        if end > len(data):
            raise LayoutError(f"piece of {length} bytes at offset {pos} runs past the "
                              f"{len(data)}-byte message")
        pos = end
    raise LayoutError(f"{len(data) - pos} byte(s) after the last piece")
