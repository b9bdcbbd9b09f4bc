"""The four frame shapes of PROTOCOL.md §2 and the FLAG table of §3, in construct.

    request        STX CMD DATA ETX LRC                 LRC = XOR(CMD .. ETX)        §2.1
    ascii reply    STX FLAG [payload] ETX LRC           LRC = XOR(FLAG .. ETX)       §2.2
    binary reply   STX NUM_H NUM_L data ETX LRC         LRC = XOR(data only)         §2.3
    BV request     STX 'B' 'V' L R ETX LRC (9 bytes)    LRC as a request             §2.4
    BV reply       STX FLAG X Y T BUMPER EMG ETX LRC    16 bytes, or 02 32 03 31     §2.4

The constructs here build frames (Checksum fills in the LRC) and parse them strictly. Stream
reassembly does not use them: it cuts frames with plain byte scans (spec/stream.py) because the
construct versions cost ten times more and compiled construct misbehaves on malformed bytes
(../PERF-NOTES.md).
"""
from __future__ import annotations

from enum import IntEnum

import construct as c

from .adapters import SignMagnitude

BAUD = 115200             # §1: 115200 baud, 8N1
BYTE_TIME = 10 / BAUD      # start + 8 data + stop bits: one byte's wire time
STX = 0x02
ETX = 0x03
STX_B = b"\x02"
ETX_B = b"\x03"


class Flag(IntEnum):
    """§3. OK, protocol error, processing fail are [doc]; the rest are what the vendor host knows."""
    OK = 0x30
    PROTOCOL_ERROR = 0x31
    PROCESSING_FAIL = 0x32
    NO_PROCESSING = 0x33
    END_OF_PACKET = 0x34
    PASS_THROUGH = 0x35
    MOTION_COMPLETE = 0x36


FLAG_MEANING = {
    Flag.OK: "OK: processed [doc]",
    Flag.PROTOCOL_ERROR: "protocol error: malformed frame, LRC, unknown command, field syntax [doc]",
    Flag.PROCESSING_FAIL: "processing fail: understood but not carried out (range, state, E-stop) [doc]",
    Flag.NO_PROCESSING: "no processing [host]",
    Flag.END_OF_PACKET: "end of packet, e.g. the answer to XD [host]",
    Flag.PASS_THROUGH: "pass through [host]",
    Flag.MOTION_COMPLETE: "motion complete [host]",
}
FLAG_VALUES = frozenset(int(f) for f in Flag)


def lrc(data: bytes) -> int:
    """XOR of every byte. A plain loop is fastest on short frames; long buffers fold as one int."""
    if len(data) > 64:
        return _xor_fold(data)
    x = 0
    for b in data:
        x ^= b
    return x


def _xor_fold(data: bytes) -> int:
    n = int.from_bytes(data, "little")
    width = len(data) * 8
    while width > 8:
        width = (width + 15) // 16 * 8
        n = (n ^ (n >> width)) & ((1 << width) - 1)
    return n & 0xFF


def _lrc_with_etx(body: bytes) -> int:
    return lrc(body) ^ ETX


RequestFrame = c.Struct(
    "stx" / c.Const(STX_B),
    "body" / c.NullTerminated(c.GreedyBytes, term=ETX_B),  # CMD + DATA; ASCII never holds 0x03
    "lrc" / c.Checksum(c.Byte, _lrc_with_etx, c.this.body),
)

AsciiReplyFrame = c.Struct(
    "stx" / c.Const(STX_B),
    "flag" / c.Byte,
    "payload" / c.NullTerminated(c.GreedyBytes, term=ETX_B),
    "lrc" / c.Checksum(c.Byte, lambda ctx: _lrc_with_etx(bytes([ctx.flag]) + ctx.payload), c.this),
)

BinaryReplyFrame = c.Struct(
    "stx" / c.Const(STX_B),
    "num" / c.Int16ub,  # bytes of data that follow; the frame is NUM + 5 bytes
    "data" / c.Bytes(c.this.num),
    "etx" / c.Const(ETX_B),
    "lrc" / c.Checksum(c.Byte, lrc, c.this.data),  # data only: not STX, NUM or ETX
)

BVRequestFrame = c.Struct(
    "stx" / c.Const(STX_B),
    "body" / c.RawCopy(c.Struct(
        "code" / c.Const(b"BV"),
        "left" / SignMagnitude(c.Int16ub, 16),
        "right" / SignMagnitude(c.Int16ub, 16),
        "etx" / c.Const(ETX_B),
    )),
    "lrc" / c.Checksum(c.Byte, lrc, c.this.body.data),
)
BV_REQUEST_LEN = 9
BV_REPLY_LEN = 16

BVReplyFrame = c.Struct(
    "stx" / c.Const(STX_B),
    "body" / c.RawCopy(c.Struct(
        "flag" / c.Byte,
        "x" / SignMagnitude(c.Int32ub, 32),
        "y" / SignMagnitude(c.Int32ub, 32),
        "heading" / c.Int16ub,
        "bumper" / c.Byte,
        "emg" / c.Byte,
        "etx" / c.Const(ETX_B),
    )),
    "lrc" / c.Checksum(c.Byte, lrc, c.this.body.data),
)


def build_request(body: bytes) -> bytes:
    """STX body ETX LRC, for an ASCII request body (command code + payload)."""
    return RequestFrame.build({"body": body})


def build_ascii_reply(flag: int, payload: bytes = b"") -> bytes:
    return AsciiReplyFrame.build({"flag": flag, "payload": payload})


def build_binary_reply(data: bytes) -> bytes:
    return BinaryReplyFrame.build({"num": len(data), "data": data})


def frame_request_fast(body: bytes) -> bytes:
    """Same bytes as build_request, without construct: the reference boards' hot path."""
    return b"\x02" + body + bytes((ETX, lrc(body) ^ ETX))


def frame_ascii_reply_fast(flag: int, payload: bytes = b"") -> bytes:
    return bytes((STX, flag)) + payload + bytes((ETX, lrc(payload) ^ flag ^ ETX))


def frame_binary_reply_fast(data: bytes) -> bytes:
    n = len(data)
    return bytes((STX, n >> 8, n & 0xFF)) + data + bytes((ETX, lrc(data)))


def binary_header(num: int) -> bytes:
    """STX NUM_H NUM_L: how a binary reply of `num` data bytes starts (§2.3)."""
    return bytes((STX, num >> 8, num & 0xFF))


def is_binary_reply(frame: bytes) -> bool:
    """A reply frame is binary when the byte after STX is below the FLAGs (it is NUM_H)."""
    return len(frame) > 1 and frame[0] == STX and frame[1] < min(FLAG_VALUES)


def fixed_ascii_reply_frame(payload_len: int) -> c.Struct:
    """An ASCII reply whose payload has fixed positions (AA, PB, CS, CP): raw payload bytes may
    be 0x03, so the length, not the first ETX, ends it (as for BV)."""
    return c.Struct(
        "stx" / c.Const(STX_B),
        "body" / c.RawCopy(c.Struct("flag" / c.Byte, "payload" / c.Bytes(payload_len),
                                    "etx" / c.Const(ETX_B))),
        "lrc" / c.Checksum(c.Byte, lrc, c.this.body.data),
    )
