"""Faults on purpose: named, documented ways a reference device misbehaves.

Integrators use them to test their error handling; the conformance suite and the fuzzer use them
to prove they catch defects (every fault here is in their test matrices). This table is the one
list of faults; `tetra-conform faults` prints it.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Fault:
    name: str
    boards: tuple
    description: str


SERIAL = ("power", "drive")
FAULTS = (
    Fault("lrc-wrong-bytes", SERIAL,
          "replies carry an LRC computed over the wrong bytes (STX included, ETX left out)"),
    Fault("no-range-checks", SERIAL,
          "values out of range are accepted with 0x30 instead of refused with 0x32"),
    Fault("malformed-0x30", SERIAL,
          "malformed frames (bad LRC, bad field syntax, unknown command) are answered 0x30, not 0x31"),
    Fault("unknown-silent", SERIAL, "unknown commands get no answer instead of 0x31"),
    Fault("late-answer", SERIAL, "every answer comes 50 ms after the profile's response timeout"),
    Fault("split-answer", SERIAL + ("tcp",),
          "answers are written in three pieces with 80 ms gaps (longer than the inter-byte timeout)"),
    Fault("num-mismatch", ("power",), "binary replies carry a NUM two bytes larger than the data sent"),
    Fault("stray-prefix", SERIAL, "two stray bytes (0xFF 0x00) are written before every reply"),
    Fault("hang-after-garbage", SERIAL,
          "after a garbage or over-long frame the board stops answering until the port is reopened"),
    Fault("watchdog-never-fires", ("drive",),
          "the communication watchdog (parameter 30) never stops the wheels"),
    Fault("len-off-by-one", ("tcp",), "responses carry a LEN one larger than their field count"),
    Fault("no-nak", ("tcp",), "requests with wrong start/end markers get no NAK"),
    Fault("drop-answer", ("tcp",), "every third request that should be answered is not"),
    Fault("one-read-one-request", ("tcp",),
          "the server handles each TCP read as one request: split or batched requests break"),
    Fault("long-field-crash", ("tcp",), "a field longer than 32 characters closes the connection"),
)
BY_NAME = {f.name: f for f in FAULTS}


class FaultError(ValueError):
    pass


def check_faults(names, board: str) -> frozenset:
    out = set()
    for n in names or ():
        f = BY_NAME.get(n)
        if f is None:
            raise FaultError(f"unknown fault {n!r}; `tetra-conform faults` lists them")
        if board not in f.boards:
            raise FaultError(f"fault {n!r} applies to {', '.join(f.boards)}, not {board}")
        out.add(n)
    return frozenset(out)


def faults_for(board: str) -> list[Fault]:
    return [f for f in FAULTS if board in f.boards]
