"""The oracle: what the grammar and the profile say must come back for an input, and whether
it did. Expectations are derived by framing the input with the grammar's own stream decoder
and judging each frame as PROTOCOL.md does (§3, §7): a valid request gets its declared answer;
a bad LRC, a bad field or an unknown command the FLAG the profile names; a value out of range
0x32; bytes that make no frame the profile's `unframeable` answer; a partial frame dropped
after the inter-byte timeout nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.exchange import Expect, SerialJudge, TcpJudge, piece_errors
from tetra_conformance.spec.grammar import GrammarError
from tetra_conformance.spec.procedures import probe_request
from tetra_conformance.spec.rules import Rule
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage, split_messages
from tetra_conformance.transport.stall import SLACK

from .inputs import FuzzInput

__all__ = ["Expect", "Problem", "SerialOracle", "TcpOracle"]

# The oracle's report vocabulary for what spec.exchange found wrong in one answer frame.
_FRAME_RULE = {Rule.WRONG_ANSWER: Rule.WRONG_ANSWER, Rule.MALFORMED_ANSWER: Rule.MALFORMED_ANSWER,
               Rule.UNEXPECTED_ANSWER: Rule.EXTRA_ANSWER}


@dataclass(frozen=True)
class Problem:
    rule: Rule   # no-answer, late-answer, answer-in-pieces, bad-lrc, malformed, wrong-answer,
                 # extra-answer, stray-bytes, malformed-answer, connection-closed, state
    detail: str
    key: str = ""  # what was expected, where that tells findings of one rule apart
    death: object = None  # target-stopped: transport.supervisor.Death, how the target went away
    # a timing judgement's evidence: (seconds measured, seconds allowed) of a value judged too
    # long (late, in pieces), and the stall of the host that could explain it (set by the
    # campaign, transport/stall.py; 0.0: sound evidence)
    measured: tuple | None = None
    stall: float = 0.0


class SerialOracle:
    def __init__(self, grammar, board, profile):
        self.g = grammar
        self.board = board
        self.judge_ = j = SerialJudge(grammar, board, profile)
        self.timeout, self.inter_byte, self.max_frame_len = j.timeout, j.inter_byte, j.max_frame_len
        self.enabled = j.enabled
        self.probe_code, self.probe = probe_request(grammar, board)
        self.listen = self.timeout + SLACK
        self._exp_cache: dict = {}
        self._answer_cache: dict = {}

    # --- what must come back --------------------------------------------------------------------

    def with_probe(self, inp: FuzzInput) -> tuple[FuzzInput, list]:
        """An input that is not one valid request is followed by a valid one (liveness).
        -> (the input to write, what must come back)."""
        if inp.kind in ("valid", "probe"):
            exps = self.expectations(inp)
            if inp.kind == "probe" or (len(exps) == 1 and exps[0].what == "ok"):
                return inp, exps
        full = FuzzInput(inp.kind, inp.chunks + ((self.probe, 0.0),), inp.base, inp.notes)
        return full, self.expectations(full)

    def expectations(self, inp: FuzzInput, write_times=None) -> list[Expect]:
        """write_times: when each piece actually went out (a real link's pauses stretch);
        without them, the pauses the input asks for."""
        # Inputs repeat (boundary values, the probe): with no timing in play, the answer to the
        # same bytes is the same, and framing them again is a campaign's largest cost.
        timeless = len(inp.chunks) == 1 or (
            all(p == 0 for _, p in inp.chunks) and (write_times is None or
                                                   write_times[-1] - write_times[0] < self.inter_byte / 2))
        if timeless:
            key = inp.data
            hit = self._exp_cache.get(key)
            if hit is not None:
                return list(hit)
        dec = StreamDecoder("request", max_frame_len=self.max_frame_len,
                            inter_byte_timeout=self.inter_byte)
        t, out = 0.0, []
        for i, (data, pause) in enumerate(inp.chunks):
            if write_times is not None and i < len(write_times):
                t = write_times[i]
            for ev in dec.feed(data, t):
                out.append(self._expect(ev))
            t += pause
        if timeless:
            if len(self._exp_cache) > 50000:
                self._exp_cache.clear()
            self._exp_cache[key] = tuple(out)
        return out

    def _expect(self, ev) -> Expect:
        return self.judge_.expected_answer(ev)

    # --- did it --------------------------------------------------------------------------------

    def done(self, exps):
        """For a real link: a callable saying when every expected answer is in."""
        want = sum(1 for e in exps if e.what != "silence")

        want_exps = [e for e in exps if e.what != "silence"]
        found = [0, 0]  # (answers found, where the next starts): the stream only grows

        def check(stream):
            i, pos = found
            while i < len(want_exps):
                ev = self._next_frame(stream, pos, want_exps[i])
                if ev is None:
                    found[:] = i, pos
                    return False
                if isinstance(ev, FramingError):
                    return True
                pos += ev.offset + len(ev.raw)
                i += 1
            found[:] = i, pos
            return want > 0
        return check

    def _next_frame(self, stream, pos, e):
        return next_frame(self.judge_, stream, pos, e)

    def judge(self, exps, pieces, write_end) -> list[Problem]:
        stream = b"".join(d for _, d in pieces)
        key = (tuple(exps), stream)
        hit = self._answer_cache.get(key)
        if hit is None:
            hit = self._judge_bytes(exps, stream)
            if len(self._answer_cache) > 50000:
                self._answer_cache.clear()
            self._answer_cache[key] = hit
        problems, starts = hit
        want = any(e.what != "silence" for e in exps)
        return list(problems) + _timing(pieces, write_end, starts, self.timeout, self.inter_byte, want)

    def _judge_bytes(self, exps, stream):
        """What the bytes say, whatever their timing: (problems, offsets where answers start)."""
        want = [e for e in exps if e.what != "silence"]
        problems, pos, starts = [], 0, set()
        for e in want:
            ev = self._next_frame(stream, pos, e)
            if ev is None:
                problems.append(Problem(Rule.NO_ANSWER, f"expected {e.describe()}, got "
                                        f"{stream[pos:].hex(' ') or 'nothing'} within "
                                        f"{self.listen * 1e3:.0f} ms", e.key))
                break
            if isinstance(ev, FramingError):
                problems.append(Problem(Rule.MALFORMED_ANSWER, f"expected {e.describe()}: {ev}"))
                break
            if ev.offset:
                problems.append(Problem(Rule.STRAY_BYTES, f"{ev.offset} byte(s) before the answer: "
                                        f"{stream[pos:pos + ev.offset].hex(' ')}"))
            starts.add(pos + ev.offset)
            pos += ev.offset + len(ev.raw)
            problems += self._check(e, ev.raw)
        else:
            if pos < len(stream):
                problems.append(Problem(Rule.EXTRA_ANSWER, f"{len(stream) - pos} byte(s) beyond the "
                                        f"{len(want)} answer(s) expected: {stream[pos:pos + 24].hex(' ')}"))
        return tuple(problems), frozenset(starts)

    def _check(self, e, raw):
        v = self.judge_.judge_frame(e, raw)
        # spec's rule ids as they are (bad-lrc, out-of-range, ...): replay and clientcheck name
        # the same bytes the same way; only an answer where silence belongs is renamed
        return [Problem(_FRAME_RULE.get(x.rule, x.rule), x.text,
                        e.key if x.rule is Rule.WRONG_ANSWER else "") for x in v.errors]

    # --- state invariants: what was set is read back ---------------------------------------------

    def readback(self, inp: FuzzInput):
        """For a valid setter whose grammar declaration names where it reads back (PO -> PI,
        PE -> PD, XB -> XL): (request to read back, check(decoded) -> Problem | None). One-bit
        setters (Po, Pe) are left to the state machines, which know the bit's neighbours."""
        if inp.kind != "valid" or inp.base is None:
            return None
        rb = self.g.lookup(inp.base, self.board).read_back
        if rb is None or rb.bit is not None:
            return None
        try:
            d = self.g.decode(inp.data, self.board)
        except GrammarError:
            return None  # a "valid" input that shrinking cut down is no longer a frame
        if d.errors or d.command != inp.base:
            return None
        want = rb.expected(d.fields)
        req = self.g.encode_request(rb.reader, rb.request_values(d.fields), self.board)

        def check(answer):
            got = rb.shown(answer.fields)
            if got != want:
                return Problem(Rule.STATE, f"{inp.base}{list(d.values)} answered OK, but {rb.reader} reads "
                                        f"back {got}, not {want}")
            return None
        return FuzzInput("probe", ((req, 0.0),), rb.reader), check


def _timing(pieces, write_end, starts, timeout, gap_limit, answered):
    return [Problem(e.rule, e.text, measured=e.measured) for e in
            piece_errors(pieces, write_end, starts, timeout, gap_limit, answered)]


NEXT_FRAME_WINDOW = 64  # bytes to decode first: most answers are shorter (the window grows 4x)


def next_frame(judge, stream, pos, e):
    """The next frame (or framing error) of the answers from `pos`, stray bytes skipped (they
    are counted by the frame's offset)."""
    # A growing window, not the whole rest: an input of thousands of requests has thousands of
    # answers, and decoding all of them for each one was quadratic. The decoder is incremental,
    # so its first event on a prefix is its first on the whole (an unfinished frame waits).
    window = NEXT_FRAME_WINDOW
    while True:
        dec = judge.reply_decoder(e)
        for ev in dec.feed(stream[pos:pos + window]):
            if isinstance(ev, FramingError) and ev.rule is Rule.STRAY_BYTES:
                continue
            return ev
        if pos + window >= len(stream):
            return None
        window *= 4


class TcpOracle:
    def __init__(self, grammar, profile):
        self.g = grammar
        self.judge_ = TcpJudge(grammar, profile)
        self.timeout = self.judge_.timeout
        self.piece_gap = self.judge_.piece_gap
        self.probe = probe_request(grammar, "tcp")[1]
        # wait as long as the profile lets a module take, and SLACK more: listening less turns a
        # slow module's every answer into "no answer", and a silence judged over just the limit
        # would be in doubt at the least stall of the host (a real target stops listening once
        # its answers are in)
        self.listen = self.timeout + SLACK

    def with_probe(self, inp):
        if inp.kind in ("valid", "probe"):
            exps = self.expectations(inp)
            if inp.kind == "probe" or (exps and exps[-1].what == "framed"):
                return inp, exps
        full = FuzzInput(inp.kind, inp.chunks + ((self.probe, 0.0),), inp.base, inp.notes)
        return full, self.expectations(full)

    def expectations(self, inp, write_times=None):
        """write_times: when each piece actually went out (a host that stalls stretches a
        pause); without them, the pauses the input asks for (spec.exchange.TcpJudge judges a
        request left unfinished that long)."""
        if len(inp.chunks) < 2:
            return [self._expect(msg) for msg in split_messages(inp.data)]
        pieces, t = [], 0.0
        for i, (data, pause) in enumerate(inp.chunks):
            if write_times is not None and i < len(write_times):
                t = write_times[i]
            pieces.append((t, data))
            t += pause
        return self.judge_.expected_answers(pieces)

    def _expect(self, msg):
        return self.judge_.expected_answer(msg)

    def done(self, exps):
        def check(stream):
            return self._parse(exps, stream, [])[1]
        return check

    def _parse(self, exps, stream, problems):
        framer = TcpFramer("response", max_len=len(stream) + 1)
        msgs = [m for m in framer.feed(stream) if isinstance(m, TcpMessage)]
        pos, starts, i = 0, set(), 0
        for e in exps:
            if e.what == "silence":
                continue
            starts.add(pos)
            if i >= len(msgs):
                problems.append(Problem(Rule.NO_ANSWER, f"expected {e.describe()}, got "
                                                        f"{stream[pos:pos + 40]!r} within "
                                                        f"{self.listen * 1e3:.0f} ms", e.key))
                return pos, False, starts
            m = msgs[i]
            i += 1
            pos = m.end
            v = self.judge_.judge_message(e, m.raw)
            for x in v.errors:  # the key: what was expected, the cause class a shrink must keep
                problems.append(Problem(x.rule, x.text, e.key))
            if v.errors and e.what in ("nak", "kill"):
                return pos, True, starts
        return pos, True, starts

    def judge(self, exps, pieces, write_end, closed=False):
        stream = b"".join(d for _, d in pieces)
        problems = []
        pos, complete, starts = self._parse(exps, stream, problems)
        if complete and pos < len(stream):
            problems.append(Problem(Rule.EXTRA_ANSWER, f"{len(stream) - pos} byte(s) beyond the answers "
                                                    f"expected: {stream[pos:pos + 40]!r}"))
        if closed:
            problems.append(Problem(Rule.CONNECTION_CLOSED, "the module closed the connection"))
        problems += _timing(pieces, write_end, starts, self.timeout, self.piece_gap,
                            any(e.what != "silence" for e in exps))
        return problems

    def readback(self, inp):
        return None
