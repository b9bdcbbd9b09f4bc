"""What a case runs against: a link, the grammar, the profile, and helpers that send a request
and judge the answer the same way for every case."""
from __future__ import annotations

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.exchange import Expect, SerialJudge, Timing
from tetra_conformance.spec.procedures import safe_stop, setup_steps

from .case import CaseFailed, CaseSkipped, check


class Context:
    def __init__(self, board, link, grammar, profile, reference=None, no_motion=False):
        self.board = board
        self.link = link
        self.grammar = grammar
        self.profile = profile
        self.reference = reference  # the in-process reference server, for events (E-stop)
        self.no_motion = no_motion
        self.judge_ = SerialJudge(grammar, board, profile)
        self.timeout, self.inter_byte = self.judge_.timeout, self.judge_.inter_byte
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
        return self.link.exchange(raw, wait or self.wait, frames=frames, expect_len=expect,
                                  drain=drain)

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
        """Ask spec.exchange whether `ex` got the answer: "ok" (the command's success shape),
        an int FLAG, or None (any clean answer). The first thing wrong fails the case."""
        what = code or "the request"
        check(ex.received, f"no answer to {what} within {self.wait * 1e3:.0f} ms")
        j = self.judge_
        if expect_flag == "ok":
            e = j.expect_flag(code, None)
        elif expect_flag is None:
            e = Expect("any", code)
        else:
            e = j.expect_flag(code, expect_flag)
        v = j.judge(e, ex.received, Timing(ex.first_byte, ex.max_gap))
        check(v.ok, f"{what}: " + "; ".join(v.errors))
        return v.decoded

    def expect_error_answer(self, raw, code, what: str):
        """For malformed input: spec says what the board answers (the profile's FLAG, the
        grammar's 0x31 or 0x32, or silence)."""
        e = self.expected(raw)
        answer = e.flag if e is not None and e.what == "flag" else None
        # A silence is judged after the response timeout: waiting longer only slows the run.
        ex = self.send(raw, code, wait=self.timeout if answer is None else None)
        if answer is None:
            check(not ex.received, f"{what}: expected no answer (profile), got {ex.received.hex(' ')}")
            return "no answer, as the profile says"
        self.judge(ex, code, answer)
        return f"answered 0x{answer:02X}"

    def expected(self, raw):
        """What spec says a board must answer to `raw` (one frame, or bytes that make none)."""
        dec = StreamDecoder("request", max_frame_len=self.judge_.max_frame_len)
        events = dec.feed(raw) + dec.flush()
        return self.judge_.expected_answer(events[0]) if events else None

    def setup(self, requires):
        for code, vals in setup_steps(requires):
            self.ask(code, vals)

    def event(self, name, *args):
        if self.reference is None:
            raise CaseSkipped("needs an event only the reference target can trigger")
        self.reference.post_event(name, *args)
        self.link.drain(0.03)

    def stop_motion(self):
        for code, vals in safe_stop(self.board):
            try:
                self.link.exchange(self.frame(code, vals), self.wait)
            except OSError:
                pass


__all__ = ["Context", "CaseFailed", "CaseSkipped", "check"]
