"""Sans-I/O judgement of an exchange: what must come back for a request, and whether it did.

This is the one place that decides it. The conformance suite (conformance/context.py), the fuzz
oracle, capture replay, clientcheck and the reference boards ask here; none compares answer
bytes itself, so they cannot disagree about the same bytes.

    expected_answer(request, state, profile, board=...) -> Expect
    judge(request, answer, timing, profile, board=...)  -> Verdict

PROTOCOL.md §3, §7: a valid request gets its declared answer; a bad LRC, bad field syntax or an
unknown command the FLAG the profile names (0x31 by default); a value out of range or a broken
cross-field rule 0x32; bytes that make no frame the profile's `unframeable` answer; a partial
frame dropped after the inter-byte timeout nothing. §6 for the TCP module: a valid request its
framed response (or nothing, or KILL's text, as declared), anything else NAK.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from .command import AsciiReply, BinaryReply, BVReply
from .framing import BV_REPLY_LEN, ETX, Flag, frame_ascii_reply_fast
from .grammar import Decoded, GrammarError, serial_grammar
from .profile import Profile, default_profile
from .rules import Error, Rule, rules_of
from .stream import Frame, FramingError, capture_decoder
from .tcp_module import KILL_TEXT, NAK, tcp_grammar
from .tcp_stream import WHITESPACE, TcpFramer, TcpMessage

# What the grammar says each kind of malformed request gets (the profile may name another).
SYNTAX_ANSWER = Flag.PROTOCOL_ERROR      # bad field syntax, a frame that is not one (§3)
REFUSED_ANSWER = Flag.PROCESSING_FAIL    # understood, not carried out: range, state (§3)
REFUSED_RULES = frozenset({Rule.OUT_OF_RANGE, Rule.CONSTRAINT})
OK_ANSWER = Flag.OK


def bv_estop_form(answer: bytes) -> str | None:
    """Which reading of drive.bv_estop_reply (§8) a BV answer under E-stop follows: "short",
    the bare FLAG 0x32 real boards send [field]; "full", the 16-byte BV frame with FLAG 0x32
    the vendor host waits for [host]; None, neither."""
    if answer == frame_ascii_reply_fast(REFUSED_ANSWER):
        return "short"
    if len(answer) == BV_REPLY_LEN and answer[1] == REFUSED_ANSWER and answer[-2] == ETX:
        return "full"
    return None


def bv_estop_description(form: str) -> str:
    return (frame_ascii_reply_fast(REFUSED_ANSWER).hex(" ") if form == "short"
            else f"the {BV_REPLY_LEN}-byte frame with FLAG 0x{REFUSED_ANSWER:02X}")


@dataclass(frozen=True)
class Expect:
    """What must come back. serial: ok | flag | silence | any; tcp: framed | nak | kill | silence."""
    what: str
    code: str | None = None
    flag: int | None = None
    also: tuple = ()            # other answers allowed (a state the judge cannot know refuses)
    fixed_len: int | None = None
    why: str = ""
    understood: bool = True     # False: rejected before its command was read (LRC, code, syntax)
    # tcp: the number of data values the answer must carry (ODOM's variant follows its
    # parameter), and request fields a response field of the same name must give back (LSV's
    # location: a name the server cut comes back wrong)
    values: int | None = None
    echo: tuple = ()            # ((field name, value), ...)

    @property
    def key(self):
        """Findings of one rule differ by this: the answer kind that was expected."""
        return self.what if self.what != "flag" else f"flag 0x{self.flag:02X}"

    @property
    def answers(self) -> bool:
        return self.what != "silence"

    def describe(self):
        if self.what == "ok":
            return f"the {self.code} answer" + (f" (or FLAG {', '.join('0x%02X' % f for f in self.also)})"
                                                 if self.also else "")
        if self.what == "flag":
            return f"FLAG 0x{self.flag:02X}" + (f" ({self.why})" if self.why else "")
        if self.what == "any":
            return f"an answer to {self.code or 'the request'}"
        if self.what == "framed":
            return f"a {self.code} response" + (" or NAK" if self.also else "")
        if self.what == "nak":
            return "NAK" + (f" ({self.why})" if self.why else "")
        if self.what == "kill":
            return "the KILL text"
        return "no answer" + (f" ({self.why})" if self.why else "")


@dataclass(frozen=True)
class Timing:
    """When an answer came: its first byte after the request's last (s), the longest gap
    inside it (s). None where not measured."""
    first_byte: float | None = None
    max_gap: float = 0.0


@dataclass(frozen=True)
class Verdict:
    errors: tuple = ()            # Error, each with its rule
    decoded: object = None        # the answer as the grammar reads it (Decoded / TcpDecoded)
    expect: Expect | None = None

    @property
    def ok(self) -> bool:
        return not self.errors

    @property
    def rules(self) -> set:
        return rules_of(self.errors)

    def __bool__(self):
        return self.ok


@dataclass(frozen=True)
class DeviceState:
    """What the judge knows holds on the device (`servo_on`, `velocity_mode` ...): a command
    whose `requires` all hold must be carried out; one whose do not may be refused (0x32)."""
    holds: frozenset = frozenset()

    def satisfied(self, requires) -> bool:
        return all(r in self.holds for r in requires)


class SerialJudge:
    def __init__(self, grammar, board, profile: Profile):
        self.g = grammar
        self.board = board
        self.profile = profile
        t = profile.timing(board)
        self.timeout, self.inter_byte = t.response_timeout, t.inter_byte
        self.max_frame_len = profile.max_frame_len(board)
        self.bad_lrc = profile.answer(board, "bad_lrc")
        self.unknown = profile.answer(board, "unknown_command")
        self.unframeable = profile.answer(board, "unframeable")
        self.enabled = {c.code for c in grammar.enabled(board)}

    # --- what must come back -------------------------------------------------------------------

    def expected_answer(self, request, state: DeviceState | None = None) -> Expect:
        """request: a stream event (Frame / FramingError, as spec.stream cuts them) or the
        bytes of one whole frame."""
        if isinstance(request, (bytes, bytearray)):
            request = Frame(bytes(request), 0)
        if isinstance(request, FramingError):
            if request.rule is Rule.PARTIAL_DROPPED:
                return Expect("silence", why="a partial frame dropped after the inter-byte timeout",
                              understood=False)
            if self.unframeable is None:
                return Expect("silence", why=f"{request.reason} (profile: unframeable = silence)",
                              understood=False)
            return Expect("flag", flag=self.unframeable, why=f"{request.reason} (profile: unframeable)",
                          understood=False)
        try:
            d = self.g.decode(request.raw, self.board)
        except GrammarError as exc:
            return Expect("flag", flag=SYNTAX_ANSWER, why=str(exc), understood=False)
        return self.expected_for(d, state)

    def expected_for(self, d: Decoded, state: DeviceState | None = None) -> Expect:
        if not d.lrc_ok:
            return self._flag(self.bad_lrc, "a bad LRC (profile: bad_lrc)")
        if d.command not in self.enabled:
            return self._flag(self.unknown, f"unknown command {d.command or d.raw[1:3]!r} "
                                            f"(profile: unknown_command)")
        if not d.syntax_ok:
            return Expect("flag", flag=SYNTAX_ANSWER, why="; ".join(d.errors) or "bad field syntax",
                          understood=False)
        if d.errors:
            return Expect("flag", flag=REFUSED_ANSWER, why="; ".join(d.errors))
        cmd = self.g.lookup(d.command, self.board)
        unsure = cmd.requires or cmd.motion
        if state is not None:
            unsure = not state.satisfied(cmd.requires)
        return Expect("ok", cmd.code, also=(REFUSED_ANSWER,) if unsure else (),
                      fixed_len=cmd.ok_reply_len)

    @staticmethod
    def _flag(flag, why):
        return Expect("silence", why=why, understood=False) if flag is None else \
            Expect("flag", flag=flag, why=why, understood=False)

    def expect_flag(self, code: str | None, flag: int | None) -> Expect:
        """An expectation stated by whoever knows the state (a conformance case): `flag` None
        means the command's success answer."""
        if flag is None:
            cmd = self.g.lookup(code, self.board)
            return Expect("ok", cmd.code, fixed_len=cmd.ok_reply_len)
        return Expect("flag", code=code, flag=flag)

    def reply_decoder(self, expect: Expect | None = None):
        """A stream decoder for the answers to `expect` (fixed-length answers may hold 0x03)."""
        dec = capture_decoder("reply")
        if expect is not None and expect.what == "ok" and expect.fixed_len:
            dec.expect(expect.fixed_len)
        return dec

    # --- did it --------------------------------------------------------------------------------

    def judge_frame(self, e: Expect, raw: bytes) -> Verdict:
        """One answer frame (as a reply decoder cut it) against what was expected."""
        try:
            d = self.g.decode(raw, self.board, e.code if e.what in ("ok", "any") else None)
        except GrammarError as exc:
            return Verdict((Error(Rule.MALFORMED_ANSWER, 0, None, f"{raw.hex(' ')}: {exc}"),), None, e)
        if not d.lrc_ok:
            bad = next(x for x in d.errors if getattr(x, "rule", None) is Rule.BAD_LRC)
            return Verdict((Error(Rule.BAD_LRC, bad.offset, "lrc",
                                  f"answer {raw.hex(' ')}: {'; '.join(d.errors)}"),), d, e)
        wrong = Verdict((Error(Rule.WRONG_ANSWER, 1, "flag",
                               f"expected {e.describe()}, got {raw.hex(' ')}"),), d, e)
        if e.what == "flag":
            if d.kind != "ascii" or d.flag != e.flag or d.payload:
                return wrong
            return Verdict((), d, e)
        if e.what == "silence":
            return Verdict((Error(Rule.UNEXPECTED_ANSWER, 0, None,
                                  f"expected {e.describe()}, got {raw.hex(' ')}"),), d, e)
        if e.what == "ok":
            if d.kind == "ascii" and d.flag in e.also and not d.payload:
                return Verdict((), d, e)
            if not self.is_success(e.code, d):
                return wrong
        if d.errors:
            return Verdict((_restate(d.errors, f"{e.code or 'the'} answer {raw.hex(' ')}: "),), d, e)
        return Verdict((), d, e)

    def is_success(self, code, d: Decoded) -> bool:
        """Is `d` of the shape `code`'s success answer declares?"""
        reply = self.g.lookup(code, self.board).reply
        if isinstance(reply, BinaryReply):
            return d.kind == "binary"
        if isinstance(reply, BVReply):
            return d.kind == "bv"
        return d.kind == "ascii" and d.flag == reply.ok and (
            not isinstance(reply, AsciiReply) or bool(d.fields))

    def judge(self, request, answer: bytes, timing: Timing | None = None) -> Verdict:
        """Everything that came back for one request (`request`: its bytes, a stream event or
        an Expect) must be exactly the one expected answer, in time and in one burst."""
        e = request if isinstance(request, Expect) else self.expected_answer(request)
        errors = []
        if e.what == "silence":
            if answer:
                errors.append(Error(Rule.UNEXPECTED_ANSWER, 0, None,
                                    f"expected {e.describe()}, got {answer.hex(' ')}"))
            return Verdict(tuple(errors), None, e)
        if not answer:
            return Verdict((Error(Rule.NO_ANSWER, None, None, f"expected {e.describe()}, got nothing"),),
                           None, e)
        errors += self.timing_errors(timing)
        dec = self.reply_decoder(e)
        events = dec.feed(answer) + dec.flush()
        frames = [ev for ev in events if not isinstance(ev, FramingError)]
        strays = [ev for ev in events if isinstance(ev, FramingError)]
        if strays:
            errors.append(Error(strays[0].rule, strays[0].offset, None, str(strays[0])))
        if len(frames) != 1:
            rule = Rule.NO_ANSWER if not frames else Rule.EXTRA_ANSWER
            errors.append(Error(rule, None, None, f"expected one answer frame, got {len(frames)}"))
            return Verdict(tuple(errors), None, e)
        v = self.judge_frame(e, frames[0].raw)
        return Verdict(tuple(errors) + v.errors, v.decoded, e)

    def timing_errors(self, timing: Timing | None) -> list:
        out = []
        if timing is None:
            return out
        if timing.first_byte is not None and timing.first_byte > self.timeout:
            out.append(Error(Rule.LATE_ANSWER, 0, None,
                             f"first byte {timing.first_byte * 1e3:.1f} ms after the request, the "
                             f"profile allows {self.timeout * 1e3:.0f} ms",
                             (timing.first_byte, self.timeout)))
        if timing.max_gap > self.inter_byte:
            out.append(Error(Rule.ANSWER_IN_PIECES, None, None,
                             f"{timing.max_gap * 1e3:.1f} ms between two pieces of one answer "
                             f"(limit {self.inter_byte * 1e3:.0f} ms)", (timing.max_gap, self.inter_byte)))
        return out


def _restate(errors, prefix) -> Error:
    """A decode's errors as one: the first one's rule and place, every text."""
    first = errors[0]
    return Error(getattr(first, "rule", Rule.MALFORMED), getattr(first, "offset", None),
                 getattr(first, "field", None), prefix + "; ".join(errors))


def piece_errors(pieces, write_end, starts, timeout, gap_limit, answered) -> list:
    """Timing of answers that came as (seconds, bytes) pieces: the first byte within `timeout`
    of `write_end`, and no gap over `gap_limit` inside one answer (a gap where an answer
    starts, an offset in `starts`, is between answers)."""
    out = []
    if not pieces or not answered:
        return out
    first = pieces[0][0] - write_end
    if first > timeout:
        out.append(Error(Rule.LATE_ANSWER, 0, None,
                         f"first byte {first * 1e3:.1f} ms after the request, the "
                         f"profile allows {timeout * 1e3:.0f} ms", (first, timeout)))
    off = 0
    for (t0, d0), (t1, _) in zip(pieces, pieces[1:]):
        off += len(d0)
        if off not in starts and t1 - t0 > gap_limit:
            out.append(Error(Rule.ANSWER_IN_PIECES, off, None,
                             f"{(t1 - t0) * 1e3:.1f} ms between two pieces of "
                             f"one answer (limit {gap_limit * 1e3:.0f} ms)", (t1 - t0, gap_limit)))
            break
    return out


class TcpJudge:
    """§6 for the TCP/IP module."""

    def __init__(self, grammar, profile: Profile | None = None):
        self.g = grammar
        profile = profile or default_profile()
        t = profile.timing("tcp")
        self.timeout, self.piece_gap = t.response_timeout, t.inter_byte
        # a module's declared deviations: commands it leaves unanswered, its unknown-command answer
        self.silent = profile.tcp_silent()
        self.unknown_silent = profile.get("tcp", "unknown_command", "NAK") == "silence"
        # a request that has not ended after this much quiet is closed out with NAK (§8)
        self.partial_timeout = profile.get("tcp", "partial_request_ms", 500) / 1000

    def closed_out(self) -> Expect:
        """What a request that never ended gets once the module closed it out (§8)."""
        return Expect("nak", why=f"a request left unfinished for {self.partial_timeout * 1e3:.0f} ms "
                                 f"(profile: partial_request_ms) is closed out with NAK (§8)")

    def closes_out(self, held: bytes, sent: float | None, t: float) -> bool:
        """Has the module closed out the unfinished request `held` (its last piece written at
        `sent` s) by `t`? (§8) The one place of the rule: the fuzz oracle and replay ask it."""
        return sent is not None and t - sent >= self.partial_timeout and bool(held.strip(WHITESPACE))

    def expected_answers(self, pieces) -> list[Expect]:
        """pieces: [(s when written, bytes)] of a client's stream, in order -> what each request
        must get, in order; a request left unfinished for partial_timeout or more before its next
        piece is closed out with NAK, as the module does (§8); a partial tail is left out."""
        framer = TcpFramer("request", max_len=sum(len(d) for _, d in pieces) + 1)
        out, sent = [], None
        for t, data in pieces:
            if self.closes_out(framer.pending, sent, t):
                framer.flush()
                out.append(self.closed_out())
            out += [self.expected_answer(m.raw) for m in framer.feed(data) if isinstance(m, TcpMessage)]
            sent = t
        return out

    def expected_answer(self, msg: bytes, state=None) -> Expect:
        """msg: one request as spec.tcp_stream cuts it."""
        d = self.g.decode(msg)
        if d.kind == "kill":
            return Expect("kill")
        if d.command and d.command not in self.g.commands and d.kind != "invalid":
            return self.expect_unknown(d.command)
        if d.kind != "request" or d.errors:
            return Expect("nak", why="; ".join(str(e) for e in d.errors) or f"not a request ({d.kind})")
        cmd = self.g.lookup(d.command)
        if cmd.answers == "none" or cmd.code in self.silent:
            return self._silence(cmd)
        if cmd.answers == "kill-text":
            return Expect("kill", cmd.code)
        # a command (MOD 2) may be refused with NAK for a state we do not track (no such map)
        return Expect("framed", cmd.code, also=("NAK",) if cmd.mod == 2 and state is None else (),
                      **self._shape(cmd, d.values, d.fields))

    def expect_unknown(self, code) -> Expect:
        if self.unknown_silent:
            return Expect("silence", code, why=f"unknown command {code!r} (profile: unknown_command)")
        return Expect("nak", code, why=f"unknown command {code!r} at revision {self.g.revision}")

    def _silence(self, cmd):
        why = f"{cmd.code} answers nothing (§6)" if cmd.answers == "none" else \
            f"{cmd.code} is declared silent by the profile ([tcp] silent)"
        return Expect("silence", cmd.code, why=why)

    def _shape(self, cmd, params, fields) -> dict:
        out = {}
        if cmd.data_by_param and params:
            out["values"] = len(cmd.data_for(list(params)))
        names = {f.name for f in cmd.data_for(list(params or ()))}
        echo = tuple((k, v) for k, v in (fields or {}).items() if k in names and isinstance(v, str))
        if echo:
            out["echo"] = echo
        return out

    def expect_code(self, code: str, params=None) -> Expect:
        """What a case that knows the state expects of a valid `code` request (with `params`:
        also the variant and the echoed names they ask for)."""
        cmd = self.g.lookup(code)
        if cmd.code in self.silent and cmd.answers == "framed":
            return self._silence(cmd)
        what = {"none": "silence", "kill-text": "kill"}.get(cmd.answers, "framed")
        shape = {}
        if params is not None and what == "framed":
            d = self.g.decode(self.g.encode_request(code, params))
            shape = self._shape(cmd, d.values, d.fields)
        return Expect(what, code, why="as declared (§6)", **shape)

    def judge_message(self, e: Expect, msg: bytes) -> Verdict:
        """One message (as the framer cut it, stripped) against what was expected."""
        if e.what == "nak" or (e.also and msg == NAK):
            if msg != NAK:
                return Verdict((Error(Rule.WRONG_ANSWER, 0, None,
                                      f"expected {e.describe()}, got {msg[:40]!r}"),), None, e)
            return Verdict((), None, e)
        if e.what == "kill":
            if msg != KILL_TEXT.strip().encode():
                return Verdict((Error(Rule.WRONG_ANSWER, 0, None,
                                      f"expected the KILL text, got {msg[:40]!r}"),), None, e)
            return Verdict((), None, e)
        if e.what == "silence":
            return Verdict((Error(Rule.UNEXPECTED_ANSWER, 0, None,
                                  f"expected {e.describe()}, got {msg[:80]!r}"),), None, e)
        d = self.g.decode(msg)
        if d.errors:
            return Verdict((_restate(d.errors, f"{msg[:80]!r}: "),), d, e)
        if d.kind != "response" or d.command != e.code:
            return Verdict((Error(Rule.WRONG_ANSWER, 0, None,
                                  f"expected {e.describe()}, got {msg[:80]!r}"),), d, e)
        if e.values is not None and len(d.values) != e.values:
            return Verdict((Error(Rule.WRONG_ANSWER, None, None,
                                  f"{e.code} answered {len(d.values)} value(s), the variant its "
                                  f"parameter asks for has {e.values} (§6)"),), d, e)
        for name, value in e.echo:
            if d.fields.get(name) != value:
                return Verdict((Error(Rule.WRONG_ANSWER, None, name,
                                      f"{e.code} gave back {name} {d.fields.get(name)!r} for "
                                      f"{value!r}: the name came back cut or changed"),), d, e)
        return Verdict((), d, e)

    def judge(self, request, answer: bytes, timing: Timing | None = None) -> Verdict:
        """Everything that came back for one request must be its one expected answer."""
        e = request if isinstance(request, Expect) else self.expected_answer(request)
        if e.what == "silence":
            if answer:
                return Verdict((Error(Rule.UNEXPECTED_ANSWER, 0, None,
                                      f"{e.why or f'{e.code} answers nothing (§6)'}, got "
                                      f"{answer[:80]!r}"),), None, e)
            return Verdict((), None, e)
        if not answer:
            return Verdict((Error(Rule.NO_ANSWER, None, None,
                                  f"expected {e.describe()}, got nothing within "
                                  f"{self.timeout * 1e3:.0f} ms"),), None, e)
        if e.what == "kill" and answer != KILL_TEXT.encode():
            return Verdict((Error(Rule.WRONG_ANSWER, 0, None, f"expected the unframed text "
                                  f"{KILL_TEXT!r}, got {answer[:80]!r}"),), None, e)
        errors = []
        if timing is not None and timing.first_byte is not None and timing.first_byte > self.timeout:
            errors.append(Error(Rule.LATE_ANSWER, 0, None,
                                f"first byte {timing.first_byte * 1e3:.0f} ms after the request, the "
                                f"profile allows {self.timeout * 1e3:.0f} ms", (timing.first_byte, self.timeout)))
        if timing is not None and timing.max_gap > self.piece_gap:
            errors.append(Error(Rule.ANSWER_IN_PIECES, None, None,
                                f"the answer came in pieces {timing.max_gap * 1e3:.0f} ms apart",
                                (timing.max_gap, self.piece_gap)))
        framer = TcpFramer("response")
        msgs = [m for m in framer.feed(answer) if isinstance(m, TcpMessage)]
        if len(msgs) != 1 or framer.pending.strip():
            errors.append(Error(Rule.EXTRA_ANSWER if msgs else Rule.NO_ANSWER, None, None,
                                f"expected one answer, got {answer[:120]!r}"))
            return Verdict(tuple(errors), None, e)
        v = self.judge_message(e, msgs[0].raw)
        return Verdict(tuple(errors) + v.errors, v.decoded, e)


# --- the functions the issue names: for callers that hold a profile and a board ----------------

@lru_cache(maxsize=32)
def judge_for(board: str, revision: str | None = None, profile: Profile | None = None):
    """The judge of one board at a revision under a profile (cached: they are immutable)."""
    profile = profile or default_profile()
    revision = revision or profile.revision_for(board)
    if board == "tcp":
        return TcpJudge(tcp_grammar(revision), profile)
    return SerialJudge(serial_grammar(revision, profile), board, profile)


def expected_answer(request, state=None, profile: Profile | None = None, *, board: str,
                    revision: str | None = None) -> Expect:
    return judge_for(board, revision, profile).expected_answer(request, state)


def judge(request, answer: bytes, timing: Timing | None = None, profile: Profile | None = None, *,
          board: str, revision: str | None = None) -> Verdict:
    return judge_for(board, revision, profile).judge(request, answer, timing)
