"""What every host program of the corpus shares (tests/hosts/*.py, run as `python HOST BOARD
PORT`): the requests it sends, built from the grammar (spec's encoders and procedures, no
frame written out), and the grammar's own reply decoder to know where an answer ends.

A correct host checks every answer it got against spec.exchange and exits 1 if one is missing
or wrong: a host that did not get its answers has not shown anything.
"""
from __future__ import annotations

import sys
import time
from typing import NamedTuple

from tetra_conformance.spec import Frame, default_profile, load_profile, serial_grammar
from tetra_conformance.spec.command import BinaryReply
from tetra_conformance.spec.exchange import SerialJudge
from tetra_conformance.spec.framing import ETX_B
from tetra_conformance.spec.procedures import PARAM_TABLES, safe_stop, sample_values, setup_steps
from tetra_conformance.spec.tcp_module import tcp_grammar
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage

ANSWER_WITHIN = 5.0  # s a host waits for one answer before it counts it missing


class Request(NamedTuple):
    code: str
    raw: bytes
    expect: object      # spec.exchange.Expect
    etx_ends_it: bool   # its answer holds no ETX before its own (no binary or fixed-position answer)


def args() -> tuple[str, str]:
    if len(sys.argv) < 3:
        sys.exit(f"usage: {sys.argv[0]} power|drive|tcp PORT")
    return sys.argv[1], sys.argv[2]


def grammar(profile: str | None = None):
    p = load_profile(profile) if profile else default_profile()
    return serial_grammar(p.revision, p)


def judge(board, g=None):
    g = g or grammar()
    return SerialJudge(g, board, g.profile)


def etx_ends(cmd) -> bool:
    return cmd.ok_reply_len is None and not isinstance(cmd.reply, BinaryReply)


def session(board: str, etx_only: bool = False) -> list[Request]:
    """Every command the board answers, each after the setup its `requires` names, with small
    safe values (spec.procedures.sample_values); then the safe stop; a PW is followed by PF.
    etx_only: only commands whose answer a reader can cut at its ETX (setup steps included)."""
    g = grammar()
    steps = []
    for cmd in g.enabled(board):
        if etx_only and not etx_ends(cmd):
            continue
        steps += setup_steps(cmd.requires)
        steps.append((cmd.code, tuple(sample_values(g, g.profile, cmd, "mid"))))
    steps += list(safe_stop(board))
    tables = PARAM_TABLES.get(board)
    if tables and any(code == tables[1] for code, _ in steps):
        steps.append((tables[2], ()))  # what PW wrote is saved (PF)
    j = judge(board, g)
    out = []
    for code, values in steps:
        raw = g.encode_request(code, list(values), board)
        out.append(Request(code, raw, j.expected_answer(raw), etx_ends(g.lookup(code, board))))
    return out


class Answer:
    """One answer being read: feed it what the host read; `done` once the grammar's reply
    decoder cut a whole frame (or the host gave up waiting). Made right after the request was
    sent; it keeps when each read came, so a host that did not get its answer says what it
    did get, and when."""

    def __init__(self, board: str, req: Request, j=None):
        self.req = req
        self.judge = j or judge(board)
        self.dec = self.judge.reply_decoder(req.expect)
        self.frame: bytes | None = None
        self.sent = time.monotonic()
        self.deadline = self.sent + ANSWER_WITHIN
        self.reads: list[tuple[float, bytes]] = []  # (s after sending, what a read returned)

    def feed(self, data: bytes) -> None:
        if data:
            self.reads.append((time.monotonic() - self.sent, data))
        for ev in self.dec.feed(data):
            if isinstance(ev, Frame) and self.frame is None:
                self.frame = ev.raw

    @property
    def done(self) -> bool:
        return self.frame is not None or time.monotonic() > self.deadline

    def problem(self) -> str | None:
        if self.frame is None:
            return f"{self.req.code}: no whole answer within {ANSWER_WITHIN:g} s ({self.what_came()})"
        v = self.judge.judge_frame(self.req.expect, self.frame)
        return None if v.ok else f"{self.req.code}: {'; '.join(v.errors)} ({self.what_came()})"

    def what_came(self) -> str:
        if not self.reads:
            return "nothing came"
        return "read " + ", ".join(f"{d.hex(' ')} at {t:.3f} s" for t, d in self.reads[:8]) + \
            (f" and {len(self.reads) - 8} read(s) more" if len(self.reads) > 8 else "") + \
            " after sending"


def read_to_etx_then_lrc(port, a: Answer) -> None:
    """Read answer `a` as the hosts that read up to the ETX, then the LRC, do. A read_until cut
    short by the port's timeout (1 s since it began, even mid-frame: a host descheduled that
    long) is read on to the ETX, then the LRC until it comes, within the answer's time."""
    head = b""
    while not head.endswith(ETX_B) and not a.done:
        piece = port.read_until(ETX_B)
        head += piece
        a.feed(piece)
    while not a.done:  # then the LRC
        a.feed(port.read(1))


def finish(answers: list[Answer]) -> int:
    """Print what went wrong and return the exit code (0: every answer whole and right)."""
    problems = [p for p in (a.problem() for a in answers) if p]
    for p in problems:
        print(f"host: {p}", file=sys.stderr)
    return 1 if problems else 0


# --- the TCP module -----------------------------------------------------------------------------

def tcp_session() -> list[tuple[str, bytes]]:
    """Every read (MOD 1) the module answers framed, with no parameter it needs."""
    g = tcp_grammar()
    return [(code, g.encode_request(code, ())) for code, cmd in g.commands.items()
            if cmd.mod == 1 and cmd.answers == "framed" and not cmd.motion
            and not cmd.changes_state and not any(not p.optional for p in cmd.params)]


class TcpAnswer:
    def __init__(self, code: str):
        self.code = code
        self.framer = TcpFramer("response")
        self.message: bytes | None = None
        self.deadline = time.monotonic() + ANSWER_WITHIN

    def feed(self, data: bytes) -> None:
        for m in self.framer.feed(data):
            if isinstance(m, TcpMessage) and self.message is None:
                self.message = m.raw

    @property
    def done(self) -> bool:
        return self.message is not None or time.monotonic() > self.deadline

    def problem(self) -> str | None:
        if self.message is None:
            return f"{self.code}: no whole answer within {ANSWER_WITHIN:g} s"
        d = tcp_grammar().decode(self.message)
        return None if not d.errors and d.command == self.code else \
            f"{self.code}: {'; '.join(d.errors) or d.command}"


def c_host_args(board: str) -> list[str]:
    """The C host's arguments (termios_host.c): each request as HEX:MODE, how to cut its answer."""
    g = grammar()
    out = []
    for req in session(board):
        cmd = g.lookup(req.code, board)
        mode = "B" if isinstance(cmd.reply, BinaryReply) else \
            f"F{cmd.ok_reply_len}" if cmd.ok_reply_len else "E"
        out.append(f"{req.raw.hex()}:{mode}")
    return out


def read_whole(port, board: str, raw: bytes) -> bytes | None:
    """Send one request and read its whole answer byte by byte (None if none came)."""
    j = judge(board)
    port.write(raw)
    a = Answer(board, Request("?", raw, j.expected_answer(raw), False), j)
    while not a.done:
        a.feed(port.read(1))
    return a.frame
