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
    # it ends the server's process, as a crash does: our reference runs as a child process
    # of the harness then (a thread would take the harness down with it)
    ends_process: bool = False


SERIAL = ("power", "drive")
FAULTS = (
    Fault("lrc-wrong-bytes", SERIAL,
          "replies carry an LRC computed over the wrong bytes (STX included, ETX left out)"),
    Fault("no-range-checks", SERIAL,
          "values out of range are accepted with 0x30 instead of refused with 0x32"),
    Fault("malformed-0x30", SERIAL,
          "malformed frames (bad LRC, bad field syntax, unknown command) are answered 0x30, not 0x31"),
    Fault("unknown-silent", SERIAL + ("tcp",),
          "unknown commands get no answer instead of 0x31 (TCP: instead of NAK)"),
    Fault("late-answer", SERIAL, "every answer comes 50 ms after the profile's response timeout"),
    Fault("split-answer", SERIAL + ("tcp",),
          "answers are written in three pieces with 80 ms gaps (longer than the inter-byte timeout)"),
    Fault("num-mismatch", ("power",), "binary replies carry a NUM two bytes larger than the data sent"),
    Fault("stray-prefix", SERIAL, "two stray bytes (0xFF 0x00) are written before every reply"),
    Fault("hang-after-garbage", SERIAL,
          "after a garbage or over-long frame the board stops answering until the port is reopened"),
    Fault("reboot-after-garbage", SERIAL,
          "after a garbage or over-long frame the board resets, as firmware does on a watchdog "
          "reset: silent for 1.5 s, then back in its power-on state (servo off, position mode, "
          "odometry zero, parameters as saved)"),
    Fault("watchdog-never-fires", ("drive",),
          "the communication watchdog (parameter 30) never stops the wheels"),
    Fault("len-off-by-one", ("tcp",), "responses carry a LEN one larger than their field count"),
    Fault("no-nak", ("tcp",), "requests with wrong start/end markers get no NAK"),
    Fault("drop-answer", ("tcp",), "every third request that should be answered is not"),
    Fault("one-read-one-request", ("tcp",),
          "the server handles each TCP read as one request: split or batched requests break"),
    Fault("long-field-crash", ("tcp",), "a field longer than 32 characters closes the connection"),
    # the hazards of a server built the way the vendor built its own (PROTOCOL.md §8)
    Fault("token-table-16", ("tcp",),
          "requests go into a table of 16 tokens of 16 bytes: a token is cut to 15 characters (a "
          "long name is saved and answered cut) and a request of more than 16 tokens kills its "
          "connection's handler"),
    Fault("lenient-len", ("tcp",), "LEN is never checked: a request with a wrong LEN is answered as if right"),
    Fault("accept-sleep", ("tcp",),
          "the accept loop sleeps a second per connection: a new connection waits past the timeout"),
    Fault("leak-connections", ("tcp",),
          "client sockets are never closed: after 1000 connections no new one is served"),
    Fault("null-param-crash", ("tcp",),
          "a request with too few parameters (a NULL read) kills the server process (SIGSEGV)",
          ends_process=True),
    Fault("overflow-4096", ("tcp",),
          "a request of more than 4096 bytes kills the server process (SIGSEGV)", ends_process=True),
    Fault("odom-variants-swapped", ("tcp",),
          "ODOM,1 is answered with the velocities and ODOM,2 with the odometry"),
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


def ending_the_process(names) -> frozenset:
    """The faults among `names` that end the server's process."""
    return frozenset(n for n in names or () if n in BY_NAME and BY_NAME[n].ends_process)


def faults_for(board: str) -> list[Fault]:
    return [f for f in FAULTS if board in f.boards]
