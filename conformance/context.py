"""What a case runs against: a link, the grammar, the profile, and helpers that send a request
and judge the answer the same way for every case."""
from __future__ import annotations

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.command import AsciiReply, BinaryReply, BVReply

from .case import CaseFailed, CaseSkipped, check

SETUP = {  # how to reach the state a command `requires` (spec/command.py), §5
    "velocity_mode": ("CZ", (1, 1)), "position_mode": ("CZ", (0, 0)),
    "servo_on": ("DB", (1, 1)), "servo_off": ("DB", (0, 0)),
}


class Context:
    def __init__(self, board, link, grammar, profile, reference=None, no_motion=False):
        self.board = board
        self.link = link
        self.grammar = grammar
        self.profile = profile
        self.reference = reference  # the in-process reference server, for events (E-stop)
        self.no_motion = no_motion
        sec = profile.board(board)
        self.timeout = sec.get("response_timeout_ms", 100) / 1000
        self.inter_byte = sec.get("inter_byte_timeout_ms", 50) / 1000
        self.wait = self.timeout + 0.2  # how long we listen: late answers are seen as late
        link.silence_window = self.timeout

    # --- sending ---------------------------------------------------------------------------

    def frame(self, code, values=()):
        return self.grammar.encode_request(code, list(values), self.board)

    def send(self, raw: bytes, code: str | None = None, frames: int = 1, wait: float | None = None,
             drain: bool = True):
        cmd = self.grammar.match_code(raw[1:4], self.board) if code is None and len(raw) > 3 else \
            (self.grammar.lookup(code, self.board) if code else None)
        expect = cmd.ok_reply_len if cmd is not None else None
        ex = self.link.exchange(raw, wait or self.wait, frames=frames, expect_len=expect,
                                drain=drain)
        ex.command = cmd.code if cmd is not None else None
        return ex

    def replies(self, ex, code=None):
        """(frames decoded, stray framing errors) of what came back."""
        dec = StreamDecoder("reply")
        cmd = self.grammar.lookup(code, self.board) if code else None
        if cmd is not None:
            dec.expect(cmd.ok_reply_len)
        events = dec.feed(ex.received) + dec.flush()
        frames = [self.grammar.decode(e.raw, self.board, code) for e in events
                  if not isinstance(e, FramingError)]
        strays = [e for e in events if isinstance(e, FramingError)]
        return frames, strays

    def ask(self, code, values=(), expect_flag="ok", raw=None):
        """Send a request and require exactly one clean answer of the declared shape.
        expect_flag: "ok" (the command's success shape), an int FLAG, or None (any)."""
        ex = self.send(raw or self.frame(code, values), code)
        return self.judge(ex, code, expect_flag), ex

    def judge(self, ex, code, expect_flag="ok"):
        try:
            return self._judge(ex, code, expect_flag)
        except CaseFailed as exc:  # say which exchange, command and step it came from
            if exc.exchange is None:
                exc.exchange, exc.command, exc.step = ex, code, self.link.step
                exc.expected = self.expected(code, expect_flag)
            raise

    def expected(self, code, expect_flag="ok"):
        """What the judge wanted, for the report: the bytes where the answer is fixed."""
        within = f"first byte within {self.timeout * 1e3:.0f} ms"
        cmd = self.grammar.lookup(code, self.board) if code and code in self.grammar.commands[self.board] else None
        if expect_flag not in ("ok", None):
            if cmd is not None:
                return f"{self.grammar.encode_reply(cmd, flag=expect_flag).hex(' ')} (FLAG 0x{expect_flag:02X}), {within}"
            return f"FLAG 0x{expect_flag:02X}, {within}"
        if cmd is None:
            return f"one answer frame, {within}"
        if isinstance(cmd.reply, BinaryReply):
            return f"a binary answer (NUM, words, ETX, LRC), {within}"
        if isinstance(cmd.reply, BVReply):
            return f"the 16-byte BV answer, {within}"
        if isinstance(cmd.reply, AsciiReply):
            return f"FLAG 0x{cmd.reply.ok:02X} with {code}'s payload fields, {within}"
        return f"{self.grammar.encode_reply(cmd).hex(' ')} (FLAG 0x{cmd.reply.ok:02X}), {within}"

    def _judge(self, ex, code, expect_flag="ok"):
        code = code or "the request"
        check(ex.received, f"no answer to {code} within {self.wait * 1e3:.0f} ms", "unanswered")
        check(ex.first_byte <= self.timeout,
              f"{code}: first byte after {ex.first_byte * 1e3:.1f} ms, the profile allows "
              f"{self.timeout * 1e3:.0f} ms", "late-answer")
        check(ex.max_gap <= self.inter_byte,
              f"{code}: the answer came in pieces, {ex.max_gap * 1e3:.1f} ms between them "
              f"(inter-byte timeout {self.inter_byte * 1e3:.0f} ms)", "answer-in-pieces")
        frames, strays = self.replies(ex, code if code != "the request" else None)
        check(not strays, f"{code}: {strays[0]}" if strays else "", "stray-bytes")
        check(len(frames) == 1, f"{code}: expected one answer frame, got {len(frames)}", "wrong-shape")
        d = frames[0]
        check(d.lrc_ok, f"{code}: answer {d.raw.hex(' ')}: " + "; ".join(d.errors), "bad-lrc")
        check(not d.errors, f"{code}: answer {d.raw.hex(' ')}: " + "; ".join(d.errors), "wrong-shape")
        if expect_flag == "ok":
            cmd = self.grammar.lookup(code, self.board)
            if isinstance(cmd.reply, BinaryReply):
                check(d.kind == "binary", f"{code}: expected a binary answer, got {d.kind} "
                                          f"{'FLAG 0x%02X' % d.flag if d.flag is not None else ''}",
                      "wrong-shape")
            elif isinstance(cmd.reply, BVReply):
                check(d.kind == "bv", f"{code}: expected the 16-byte BV answer, got {d.raw.hex(' ')}",
                      "wrong-shape")
            else:
                check(d.flag == cmd.reply.ok, f"{code}: expected FLAG 0x{cmd.reply.ok:02X}, got "
                                              f"{'0x%02X' % d.flag if d.flag is not None else d.kind}",
                      "wrong-answer")
                if isinstance(cmd.reply, AsciiReply):
                    check(d.fields, f"{code}: the answer lacks its payload fields", "wrong-shape")
        elif expect_flag is not None:
            check(d.flag == expect_flag, f"{code}: expected FLAG 0x{expect_flag:02X}, got "
                                         f"{'0x%02X' % d.flag if d.flag is not None else d.kind}"
                                         f" ({d.raw.hex(' ')})", "wrong-answer")
        return d

    def expect_error_answer(self, raw, code, answer: str, what: str):
        """For malformed input: `answer` is the profile's "0x31", "0x30" or "silence"."""
        # A silence is judged after the response timeout: waiting longer only slows the run.
        ex = self.send(raw, code, wait=self.timeout if answer == "silence" else None)
        if answer == "silence":
            check(not ex.received, f"{what}: expected no answer (profile), got {ex.received.hex(' ')}")
            return "no answer, as the profile says"
        flag = int(answer, 16)
        self.judge(ex, code, flag)
        return f"answered 0x{flag:02X}"

    def setup(self, requires):
        with self.step("setup"):
            for req in requires:
                code, vals = SETUP[req]
                self.ask(code, vals)

    def step(self, name):
        """`with ctx.step("restore"):` tags the exchanges inside (setup/test/restore)."""
        from contextlib import contextmanager

        @contextmanager
        def tagged():
            old, self.link.step = self.link.step, name
            try:
                yield
            finally:
                self.link.step = old
        return tagged()

    def event(self, name, *args):
        if self.reference is None:
            raise CaseSkipped("needs an event only the reference target can trigger")
        self.reference.post_event(name, *args)
        self.link.drain(0.03)

    def stop_motion(self):
        if self.board == "drive":
            with self.step("restore"):
                for code, vals in (("BE", (0, 0)), ("DB", (0, 0)), ("CZ", (0, 0))):
                    try:
                        self.link.exchange(self.frame(code, vals), self.wait).command = code
                    except OSError:
                        pass


__all__ = ["Context", "CaseFailed", "CaseSkipped", "check"]
