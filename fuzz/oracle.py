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
from tetra_conformance.spec.command import AsciiReply, BinaryReply, BVReply
from tetra_conformance.spec.grammar import GrammarError
from tetra_conformance.spec.profile import answer_flag
from tetra_conformance.spec.tcp_module import KILL_TEXT

from .inputs import FuzzInput

TCP_PIECE_GAP = 0.05  # the TCP suite's limit on gaps inside one answer


@dataclass(frozen=True)
class Expect:
    what: str                   # serial: ok | flag | silence; tcp: framed | nak | kill | silence
    code: str | None = None
    flag: int | None = None
    also: tuple = ()            # other FLAGs allowed (a state the fuzzer cannot know refuses)
    fixed_len: int | None = None
    why: str = ""

    @property
    def key(self):
        """Findings of one rule differ by this: the answer kind that was expected."""
        return self.what if self.what != "flag" else f"flag 0x{self.flag:02X}"

    def describe(self):
        if self.what == "ok":
            return f"the {self.code} answer" + (f" (or FLAG {', '.join('0x%02X' % f for f in self.also)})"
                                                 if self.also else "")
        if self.what == "flag":
            return f"FLAG 0x{self.flag:02X} ({self.why})"
        if self.what == "framed":
            return f"a {self.code} response" + (" or NAK" if self.also else "")
        if self.what == "nak":
            return f"NAK ({self.why})"
        if self.what == "kill":
            return "the KILL text"
        return f"no answer ({self.why})"


@dataclass(frozen=True)
class Problem:
    rule: str    # no-answer, late-answer, answer-in-pieces, bad-answer, wrong-answer,
                 # extra-answer, stray-bytes, malformed-answer, connection-closed, state
    detail: str
    key: str = ""  # what was expected, where that tells findings of one rule apart


class SerialOracle:
    def __init__(self, grammar, board, profile):
        self.g = grammar
        self.board = board
        sec = profile.board(board)
        self.timeout = sec.get("response_timeout_ms", 100) / 1000
        self.inter_byte = sec.get("inter_byte_timeout_ms", 50) / 1000
        self.max_frame_len = sec.get("max_frame_len", 64)
        self.bad_lrc = answer_flag(sec.get("bad_lrc", "0x31"))
        self.unknown = answer_flag(sec.get("unknown_command", "0x31"))
        self.unframeable = answer_flag(sec.get("unframeable", "silence"))
        self.enabled = {c.code for c in grammar.enabled(board)}
        self.probe_code = "AA" if board == "drive" else "PI"
        self.probe = grammar.encode_request(self.probe_code, (), board)
        self.listen = self.timeout + 0.2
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
        if isinstance(ev, FramingError):
            if "timeout" in ev.reason:
                return Expect("silence", why="a partial frame dropped after the inter-byte timeout")
            if self.unframeable is None:
                return Expect("silence", why=f"{ev.reason} (profile: unframeable = silence)")
            return Expect("flag", flag=self.unframeable, why=f"{ev.reason} (profile: unframeable)")
        try:
            d = self.g.decode(ev.raw, self.board)
        except GrammarError as exc:
            return Expect("flag", flag=0x31, why=str(exc))
        if not d.lrc_ok:
            return self._flag(self.bad_lrc, "a bad LRC (profile: bad_lrc)")
        if d.command not in self.enabled:
            return self._flag(self.unknown, f"unknown command {d.command or ev.raw[1:3]!r} "
                                            f"(profile: unknown_command)")
        if not d.syntax_ok:
            return Expect("flag", flag=0x31, why="; ".join(d.errors) or "bad field syntax")
        if d.errors:
            return Expect("flag", flag=0x32, why="; ".join(d.errors))
        cmd = self.g.lookup(d.command, self.board)
        also = (0x32,) if cmd.requires or cmd.motion else ()
        return Expect("ok", cmd.code, also=also, fixed_len=cmd.ok_reply_len)

    def _flag(self, flag, why):
        return Expect("silence", why=why) if flag is None else Expect("flag", flag=flag, why=why)

    # --- did it --------------------------------------------------------------------------------

    def done(self, exps):
        """For a real link: a callable saying when every expected answer is in."""
        want = sum(1 for e in exps if e.what != "silence")

        def check(stream):
            pos = 0
            for e in exps:
                if e.what == "silence":
                    continue
                ev = self._next_frame(stream, pos, e)
                if ev is None:
                    return False
                if isinstance(ev, FramingError):
                    return True
                pos += ev.offset + len(ev.raw)
            return want > 0
        return check

    def _next_frame(self, stream, pos, e):
        dec = StreamDecoder("reply", max_frame_len=4096, max_binary_len=0x2FFF)
        if e.what == "ok" and e.fixed_len:
            dec.expect(e.fixed_len)
        for ev in dec.feed(stream[pos:]):
            if isinstance(ev, FramingError) and "stray" in ev.reason:
                continue  # counted by the frame's offset
            return ev
        return None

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
                problems.append(Problem("no-answer", f"expected {e.describe()}, got "
                                        f"{stream[pos:].hex(' ') or 'nothing'} within "
                                        f"{self.listen * 1e3:.0f} ms", e.key))
                break
            if isinstance(ev, FramingError):
                problems.append(Problem("malformed-answer", f"expected {e.describe()}: {ev}"))
                break
            if ev.offset:
                problems.append(Problem("stray-bytes", f"{ev.offset} byte(s) before the answer: "
                                        f"{stream[pos:pos + ev.offset].hex(' ')}"))
            starts.add(pos + ev.offset)
            pos += ev.offset + len(ev.raw)
            problems += self._check(e, ev.raw)
        else:
            if pos < len(stream):
                problems.append(Problem("extra-answer", f"{len(stream) - pos} byte(s) beyond the "
                                        f"{len(want)} answer(s) expected: {stream[pos:pos + 24].hex(' ')}"))
        return tuple(problems), frozenset(starts)

    def _check(self, e, raw):
        try:
            d = self.g.decode(raw, self.board, e.code if e.what == "ok" else None)
        except GrammarError as exc:
            return [Problem("malformed-answer", f"{raw.hex(' ')}: {exc}")]
        if not d.lrc_ok:
            return [Problem("bad-answer", f"answer {raw.hex(' ')}: {'; '.join(d.errors)}")]
        if e.what == "flag":
            if d.kind != "ascii" or d.flag != e.flag or d.payload:
                return [Problem("wrong-answer", f"expected {e.describe()}, got {raw.hex(' ')}", e.key)]
            return []
        cmd = self.g.lookup(e.code, self.board)
        if d.kind == "ascii" and d.flag in e.also and not d.payload:
            return []
        if isinstance(cmd.reply, BinaryReply):
            ok = d.kind == "binary"
        elif isinstance(cmd.reply, BVReply):
            ok = d.kind == "bv"
        else:
            ok = d.kind == "ascii" and d.flag == cmd.reply.ok and (
                not isinstance(cmd.reply, AsciiReply) or bool(d.fields))
        if not ok:
            return [Problem("wrong-answer", f"expected {e.describe()}, got {raw.hex(' ')}", e.key)]
        if d.errors:
            return [Problem("bad-answer", f"{e.code} answer {raw.hex(' ')}: {'; '.join(d.errors)}")]
        return []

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
                return Problem("state", f"{inp.base}{list(d.values)} answered OK, but {rb.reader} reads "
                                        f"back {got}, not {want}")
            return None
        return FuzzInput("probe", ((req, 0.0),), rb.reader), check


def _timing(pieces, write_end, starts, timeout, gap_limit, answered):
    out = []
    if not pieces or not answered:
        return out
    first = pieces[0][0] - write_end
    if first > timeout:
        out.append(Problem("late-answer", f"first byte {first * 1e3:.1f} ms after the request, the "
                                          f"profile allows {timeout * 1e3:.0f} ms"))
    off = 0
    for (t0, d0), (t1, _) in zip(pieces, pieces[1:]):
        off += len(d0)
        if off not in starts and t1 - t0 > gap_limit:
            out.append(Problem("answer-in-pieces", f"{(t1 - t0) * 1e3:.1f} ms between two pieces of "
                                                   f"one answer (limit {gap_limit * 1e3:.0f} ms)"))
            break
    return out


class TcpOracle:
    def __init__(self, grammar, profile):
        self.g = grammar
        tcp = profile.board("tcp")
        self.timeout = tcp.get("request_timeout_ms", 1000) / 1000
        self.probe = b"DS,2,1,STATUS,XX"
        self.listen = min(self.timeout, 0.3)

    def with_probe(self, inp):
        if inp.kind in ("valid", "probe"):
            exps = self.expectations(inp)
            if inp.kind == "probe" or (exps and exps[-1].what == "framed"):
                return inp, exps
        full = FuzzInput(inp.kind, inp.chunks + ((self.probe, 0.0),), inp.base, inp.notes)
        return full, self.expectations(full)

    def expectations(self, inp, write_times=None):
        buf, out = inp.data, []
        while True:
            end = buf.find(b",XX")
            if end < 0:
                break
            msg, buf = buf[:end + 3].strip(b" \r\n\t"), buf[end + 3:]
            out.append(self._expect(msg))
        return out

    def _expect(self, msg):
        d = self.g.decode(msg)
        if d.kind == "kill":
            return Expect("kill")
        if d.kind != "request" or d.errors:
            return Expect("nak", why="; ".join(d.errors) or f"not a request ({d.kind})")
        cmd = self.g.lookup(d.command)
        if cmd.answers == "none":
            return Expect("silence", cmd.code, why=f"{cmd.code} answers nothing (§6)")
        if cmd.answers == "kill-text":
            return Expect("kill", cmd.code)
        # a command (MOD 2) may be refused with NAK for a state we do not track (no such map)
        return Expect("framed", cmd.code, also=("NAK",) if cmd.mod == 2 else ())

    def done(self, exps):
        def check(stream):
            return self._parse(exps, stream, [])[1]
        return check

    def _parse(self, exps, stream, problems):
        pos, starts = 0, set()
        for e in exps:
            if e.what == "silence":
                continue
            starts.add(pos)
            if e.what == "nak" or (e.also and stream.startswith(b"NAK", pos)):
                if not stream.startswith(b"NAK", pos):
                    if len(stream) - pos < 3:
                        problems.append(Problem("no-answer", f"expected {e.describe()}, got nothing"))
                        return pos, False, starts
                    problems.append(Problem("wrong-answer", f"expected {e.describe()}, got "
                                                            f"{stream[pos:pos + 40]!r}"))
                    return pos, True, starts
                pos += 3
            elif e.what == "kill":
                k = KILL_TEXT.encode()
                if not stream.startswith(k, pos):
                    problems.append(Problem("no-answer" if len(stream) - pos < len(k) else "wrong-answer",
                                            f"expected the KILL text, got {stream[pos:pos + 40]!r}"))
                    return pos, len(stream) - pos >= len(k), starts
                pos += len(k)
            else:
                end = stream.find(b",XX", pos)
                if end < 0:
                    problems.append(Problem("no-answer", f"expected {e.describe()}, got "
                                                         f"{stream[pos:pos + 40]!r}"))
                    return pos, False, starts
                msg = stream[pos:end + 3]
                pos = end + 3
                d = self.g.decode(msg)
                if d.errors:
                    problems.append(Problem("bad-answer", f"{msg[:80]!r}: {'; '.join(d.errors)}"))
                elif d.kind != "response" or d.command != e.code:
                    problems.append(Problem("wrong-answer", f"expected {e.describe()}, got {msg[:80]!r}"))
        return pos, True, starts

    def judge(self, exps, pieces, write_end, closed=False):
        stream = b"".join(d for _, d in pieces)
        problems = []
        pos, complete, starts = self._parse(exps, stream, problems)
        if complete and pos < len(stream):
            problems.append(Problem("extra-answer", f"{len(stream) - pos} byte(s) beyond the answers "
                                                    f"expected: {stream[pos:pos + 40]!r}"))
        if closed:
            problems.append(Problem("connection-closed", "the module closed the connection"))
        problems += _timing(pieces, write_end, starts, self.timeout, TCP_PIECE_GAP,
                            any(e.what != "silence" for e in exps))
        return problems

    def readback(self, inp):
        return None
