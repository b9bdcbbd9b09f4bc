"""What a case runs against: a link, the grammar, the profile, and helpers that send a request
and judge the answer the same way for every case."""
from __future__ import annotations

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.exchange import Expect, SerialJudge, Timing
from tetra_conformance.spec.procedures import safe_stop, setup_steps
from tetra_conformance.spec.rules import Error, Rule
from tetra_conformance.transport.stall import SLACK, doubt

from .case import CaseFailed, CaseSkipped, check


def stall_doubt(ex, errors, timeout) -> float:
    """The stall of the host that could explain every error spec found in the exchange `ex`
    (errors None: it got nothing), or 0.0: a failure such a stall explains is judged again."""
    def one(e):
        if getattr(e, "measured", None):   # what stalled before the first byte, or in the gap
            return doubt(ex.stall_to_first if e.rule is Rule.LATE_ANSWER else ex.gap_stall,
                         measured=e.measured)
        if getattr(e, "rule", None) is Rule.NO_ANSWER:  # (part of) the answer never came
            return doubt(ex.target_stall, silence=(ex.waited, timeout))
        return 0.0
    if not errors:
        return doubt(ex.target_stall, silence=(ex.waited, timeout))
    return min(one(e) for e in errors)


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
        self.wait = self.timeout + SLACK  # how long we listen: late answers are seen as late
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
        """Ask spec.exchange whether `ex` got the answer: "ok" (the command's success shape),
        an int FLAG, or None (any clean answer). The first thing wrong fails the case, with its
        rule, and the exchange, command and step (setup/test/restore) it came from."""
        what = code or "the request"
        j = self.judge_
        if expect_flag == "ok":
            e = j.expect_flag(code, None)
        elif expect_flag is None:
            e = Expect("any", code)
        else:
            e = j.expect_flag(code, expect_flag)
        errors = None
        try:
            check(ex.received, f"no answer to {what} within {self.wait * 1e3:.0f} ms", Rule.NO_ANSWER)
            v = j.judge(e, ex.received, Timing(ex.first_byte, ex.max_gap))
            errors = v.errors
            check(v.ok, f"{what}: " + "; ".join(v.errors),
                  getattr(v.errors[0], "rule", None) if v.errors else None)
        except CaseFailed as exc:
            if exc.exchange is None:
                exc.exchange, exc.command, exc.step = ex, code, self.link.step
                exc.expected = self._expected_text(e)
                exc.in_doubt = self.in_doubt(ex, errors)
            raise
        return v.decoded

    def in_doubt(self, ex, errors=None) -> float:
        return stall_doubt(ex, errors, self.timeout)

    def check_answered(self, ok, ex, detail, missing=True):
        """A case's own check of what came back: a failure with answers `missing` is a silence,
        judged again when a stall of the host could explain it (Context.in_doubt)."""
        if ok:
            return
        exc = CaseFailed(detail, Rule.NO_ANSWER if missing else None)
        exc.exchange, exc.step = ex, self.link.step
        exc.command = ex.command
        exc.in_doubt = self.in_doubt(ex) if missing else 0.0
        raise exc

    def _expected_text(self, e):
        """What the judge wanted, for the report: the bytes where the answer is fixed."""
        text = e.describe()
        if e.what == "flag" and e.code in self.grammar.commands[self.board]:
            raw = self.grammar.encode_reply(self.grammar.lookup(e.code, self.board), flag=e.flag)
            text = f"{raw.hex(' ')}: {text}"
        elif e.what == "ok" and e.code in self.grammar.commands[self.board]:
            cmd = self.grammar.lookup(e.code, self.board)
            if not cmd.request.fields or cmd.reply.__class__.__name__ == "FlagReply":
                try:
                    text = f"{self.grammar.encode_reply(cmd).hex(' ')}: {text}"
                except Exception:  # an answer with a payload has no one byte string
                    pass
        return f"{text}, first byte within {self.timeout * 1e3:.0f} ms"

    def expect_error_answer(self, raw, code, what: str):
        """For malformed input: spec says what the board answers (the profile's FLAG, the
        grammar's 0x31 or 0x32, or silence), once for every piece the stream decoder cuts the
        bytes into (an over-long frame and the stray bytes after it are two)."""
        answers = [e.flag for e in self.expected_all(raw) if e.what == "flag"]
        # A silence is judged after the response timeout: waiting longer only slows the run.
        ex = self.send(raw, code, frames=max(1, len(answers)),
                       wait=self.timeout if not answers else None)
        if not answers:
            check(not ex.received, f"{what}: expected no answer (profile), got {ex.received.hex(' ')}")
            return "no answer, as the profile says"
        if len(answers) == 1:
            self.judge(ex, code, answers[0])
            return f"answered 0x{answers[0]:02X}"
        self._judge_several(ex, code, answers, what)
        return "answered " + ", ".join(f"0x{a:02X}" for a in answers)

    def _judge_several(self, ex, code, answers, what):
        """One answer frame per FLAG in `answers`, in order, each judged by spec."""
        j = self.judge_
        expects = [j.expect_flag(code, a) for a in answers]
        dec = StreamDecoder("reply")
        events = dec.feed(ex.received) + dec.flush()
        frames = [e for e in events if not isinstance(e, FramingError)]
        errors = None
        try:
            check(ex.received, f"no answer to {what} within {self.wait * 1e3:.0f} ms", Rule.NO_ANSWER)
            errors = j.timing_errors(Timing(ex.first_byte, ex.max_gap))
            check(not errors, f"{what}: " + "; ".join(errors),
                  getattr(errors[0], "rule", None) if errors else None)
            errors = [Error(Rule.NO_ANSWER if len(frames) < len(answers) else Rule.EXTRA_ANSWER,
                            None, None, "frames")]
            check(len(frames) == len(answers) and len(events) == len(frames),
                  f"{what}: expected {len(answers)} answer frames (one per piece spec cuts the "
                  f"bytes into), got {ex.received.hex(' ')}", errors[0].rule)
            errors = []
            for e, f in zip(expects, frames):
                v = j.judge_frame(e, f.raw)
                check(v.ok, f"{what}: " + "; ".join(v.errors),
                      getattr(v.errors[0], "rule", None) if v.errors else None)
        except CaseFailed as exc:
            if exc.exchange is None:
                exc.exchange, exc.command, exc.step = ex, code, self.link.step
                exc.expected = "; ".join(self._expected_text(e) for e in expects)
                exc.in_doubt = self.in_doubt(ex, errors) if errors is None or errors else 0.0
            raise

    def expected(self, raw):
        """What spec says a board must answer to `raw` (one frame, or bytes that make none)."""
        every = self.expected_all(raw)
        return every[0] if every else None

    def expected_all(self, raw):
        """What spec says a board must answer to each piece the stream decoder cuts `raw` into."""
        dec = StreamDecoder("request", max_frame_len=self.judge_.max_frame_len)
        return [self.judge_.expected_answer(e) for e in dec.feed(raw) + dec.flush()]

    def setup(self, requires):
        with self.step("setup"):
            for code, vals in setup_steps(requires):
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
        with self.step("restore"):
            for code, vals in safe_stop(self.board):
                try:
                    self.link.exchange(self.frame(code, vals), self.wait).command = code
                except OSError:
                    pass


__all__ = ["Context", "CaseFailed", "CaseSkipped", "check"]
