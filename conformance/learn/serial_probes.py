"""Probes for a serial board (power or drive): what it answers, how long it waits, what it holds.

Every probe reads or sends something the board refuses; none writes a parameter or flash (no PW,
PF, XB, XD, CW, CF, CA). Two change live state and put it back at once: the PO mask-encoding
probe (only when the OUT and regulator masks both read below 10) and the CX heading probe (only
when AC1 and BV leave the unit open, servo off). Time to wait between two halves of a request
goes through `pause`, so a test can hand in a simulated clock.
"""
from __future__ import annotations

import statistics
import time

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.command import AsciiReply, BinaryReply
from tetra_conformance.spec.exchange import SerialJudge
from tetra_conformance.spec.fields import offset_byte
from tetra_conformance.spec.framing import ETX, STX, STX_B, frame_request_fast
from tetra_conformance.spec.profile import ANSWERS
from tetra_conformance.spec.settings import setting
from tetra_conformance.transport.stall import STALL_MIN, could_explain, judge_again

from .findings import (HIGH, LOW, MEDIUM, Finding, LearnError, Witness, bisect_boundary, hexs,
                       named, not_determined)

# The disputed settings of PROTOCOL.md §8 (spec/settings.py names them) that the probes learn.
# A probe learns the value anyway; profile_file.py leaves it out when the base lacks the key.
PLANNED = {
    "ac1_theta": ("drive", "ac1_theta"),            # tenths-decimal | tenths-integer | degrees
    "bv_heading": ("drive", "bv_heading"),          # 0.1deg | 0.01deg
    "bv_estop": ("drive", "bv_estop_reply"),        # short | full
    "drive_pe": ("drive", "pe_command"),            # answered | unknown
    "parameter_6": ("drive", "parameter_6"),        # known | unknown
    "mask": ("power", "mask_encoding"),             # decimal | byte
    "lt": ("power", "lt_meaning"),                  # led-id | bitmask
}
INTER_BYTE_MAX = 1.1    # s: a board still waiting after this is reported as "at least"
FRAME_LEN_MAX = 1024    # bytes
XL_IDS = range(100)     # XB sends two digits: no drive parameter ID above 99 can be written
# AA's idle error byte: each reading §8 knows (the vendor host's and the manual example's)
AA_IDLE_ERRORS = tuple(a.value for a in setting("drive.aa_idle_error").alternatives)


class SerialProber:
    def __init__(self, board, link, grammar, base, pause=time.sleep, no_motion=False,
                 clock=time.monotonic):
        self.board = board
        self.clock = clock
        self.link = link
        self.judge = SerialJudge(grammar, board, base)
        self.grammar = grammar
        self.base = base
        self.pause = pause
        self.no_motion = no_motion
        self.read_code = "AA" if board == "drive" else "PI"
        timing = base.timing(board)
        self.timeout = timing.response_timeout
        self.window = self.timeout  # how long a silence is listened for (narrowed by timing())
        self.inter_byte = timing.inter_byte
        self.answers_unknown = None
        self.pending: list = []     # requests that put back what a probe set, until it did
        self.witness = Witness()    # every request and its answer: a board answers alike

    # --- exchanges --------------------------------------------------------------------------------

    def frame(self, code, values=()):
        return self.grammar.encode_request(code, list(values), self.board)

    def send(self, raw, code=None, window=None, quiet=0.0, drain=True, settle=0.0, again=True):
        """Send and collect the answer; a silence is confirmed by a read (after `settle`
        seconds, when the request may have left a partial frame the board must first drop).
        The answer goes to the witness (drain=False: the second half of a split request,
        answered or not by its timing, is not); again=False: not asked again at the end (it
        changes state, or leaves a partial frame)."""
        cmd = self.grammar.lookup(code, self.board) if code else None
        ex = self.link.exchange(raw, window or self.window, frames=1, quiet=quiet,
                                expect_len=cmd.ok_reply_len if cmd else None, drain=drain)
        if not ex.received:
            if settle:
                self.pause(settle)
            self._confirm_silence(ex)
        if drain:
            def ask_again():
                self.pause(self.inter_byte + 0.01)  # (a partial frame it holds expires first)
                again_ex = self.link.exchange(raw, self.timeout + 0.5, frames=1, quiet=quiet,
                                              expect_len=cmd.ok_reply_len if cmd else None)
                return self.label(again_ex, code)
            self.witness.saw(raw, ex.received, self.label(ex, code), again, code, ask_again)
        return ex

    def same_again(self) -> list:
        """Every request asked once, asked again: the answers must agree (Witness)."""
        for raw, code in self.witness.again():
            self.send(raw, code)
        return []

    def _confirm_silence(self, ex):
        """A silence is only a silence if the next read's answer comes first: on a loaded link an
        answer can be later than the window, and would be taken for the next probe's."""
        read = self.grammar.lookup(self.read_code, self.board)
        sync = self.frame(self.read_code)
        late = b""
        got = self.link.exchange(sync, self.timeout + 0.3, frames=1, expect_len=read.ok_reply_len,
                                 drain=False)
        for _ in range(3):
            frames = self.frames(got, self.read_code)
            if frames and self.proper(frames[0], self.read_code):
                break
            late += got.received  # something else came first: the probe's late answer
            if not got.received:
                if not late:  # not even the read answers: nothing after this can be trusted
                    raise LearnError(f"the board stopped answering after {hexs(ex.sent)}: "
                                     f"{self.read_code} ({hexs(sync)}) got no answer either; "
                                     f"nothing was written")
                break
            got = self.link.exchange(b"", self.timeout + 0.3, frames=1,
                                     expect_len=read.ok_reply_len, drain=False)
        if late:
            ex.received = late
            ex.first_byte = ex.last_byte = None

    def frames(self, ex, code=None):
        fixed = self.grammar.lookup(code, self.board).ok_reply_len if code else None
        events = _cut(ex.received, fixed)
        if fixed and any(isinstance(e, FramingError) for e in events):
            # a bare FLAG 0x30 (an error answer of 0x30) is 4 bytes, not the success length
            plain = _cut(ex.received, None)
            if not any(isinstance(e, FramingError) for e in plain):
                events = plain
        out = []
        for e in events:
            if isinstance(e, FramingError):
                out.append(None)
                continue
            out.append(self.grammar.decode(e.raw, self.board, code))
        return out

    def label(self, ex, code=None) -> str:
        """What came back, in the profile's words: silence, 0x31 (a bare FLAG), answer, garbage."""
        frames = self.frames(ex, code)
        if not frames:
            return "silence"
        if code and self.proper(frames[0], code):
            return "answer"
        first = frames[0]
        if first is None or not first.lrc_ok:
            return "garbage"
        if first.kind == "ascii" and not first.payload:
            return f"0x{first.flag:02X}"
        return "answer" if code is None else "other"

    def proper(self, d, code) -> bool:
        """d is the success answer of `code`'s declared shape (spec.exchange decides), or an
        ASCII success answer whose payload another reading of §8 prints (AC1's theta): the
        probes read those bytes themselves."""
        if d is None or not d.lrc_ok:
            return False
        if self.judge.is_success(code, d):
            return True
        reply = self.grammar.lookup(code, self.board).reply
        return isinstance(reply, AsciiReply) and d.kind == "ascii" and d.flag == reply.ok \
            and bool(d.payload)

    def ask(self, code, values=(), again=True):
        """A read that must answer: the decoded answer, or None."""
        raw = self.frame(code, values)
        ex = self.send(raw, code, window=self.timeout + 0.2, again=again)
        frames = self.frames(ex, code)
        d = frames[0] if frames else None
        return (d if self.proper(d, code) else None), ex

    # --- probes --------------------------------------------------------------------------------------

    def timing(self, n=20) -> Finding:
        times, stalled = [], []
        raw = self.frame(self.read_code)
        for _ in range(n):
            d, ex = self.ask(self.read_code)
            if d is None:
                if not times and not stalled:
                    raise LearnError(f"no answer to {self.read_code} ({hexs(raw)}): "
                                     f"{hexs(ex.received)}; is this the {self.board} board?")
                continue
            # an answer over the base's timeout that a stall of this host explains measures
            # the host, not the board's pace (transport/stall.py): left out, as `check` would
            late = ex.first_byte > self.timeout
            (stalled if late and could_explain(ex.stall_to_first, ex.first_byte, self.timeout)
             else times).append(ex.first_byte)
        times = sorted(times or stalled)
        pct = {p: times[min(len(times) - 1, int(round(p / 100 * (len(times) - 1))))] for p in (50, 90, 99)}
        # Listen for a silence long enough for a late answer, but not the whole base timeout.
        self.window = max(0.05, min(self.timeout, 4 * times[-1] + 0.02))
        ms = {f"p{p}": round(v * 1e3, 2) for p, v in pct.items()}
        ms["max"] = round(times[-1] * 1e3, 2)
        ms["mean"] = round(statistics.fmean(times) * 1e3, 2)
        f = Finding((self.board, "response_time_ms"), ms,
                    f"{len(times)} x {self.read_code} ({hexs(raw)}): first byte after "
                    + ", ".join(f"{k} {v} ms" for k, v in ms.items()), setting=False)
        # A board slower than the base's timeout needs a larger one to pass `check`.
        if times[-1] > self.timeout:
            need = int(times[-1] * 1.5 * 1e3) + 1
            return [f, Finding((self.board, "response_timeout_ms"), need,
                               f"slowest of {len(times)} answers {ms['max']} ms > the base's "
                               f"{self.timeout * 1e3:.0f} ms", confidence=MEDIUM)]
        return [f]

    def _answer_probe(self, path, raw, code, what, quiet=0.02):
        ex = self.send(raw, code, quiet=quiet)
        got = self.label(ex, code)
        if got in ("answer", "other", "garbage") or (got not in ANSWERS):
            return not_determined(path, f"{what} was answered {got} ({hexs(ex.received)}), "
                                        f"none of {', '.join(ANSWERS)}",
                                  f"sent {hexs(raw)} -> {hexs(ex.received)}"), got
        return Finding(path, got, f"sent {what} {hexs(raw)} -> {hexs(ex.received)}",
                       tuple(a for a in ANSWERS if a != got)), got

    def unknown_command(self) -> Finding:
        f, got = self._answer_probe((self.board, "unknown_command"), frame_request_fast(b"ZZ"), None,
                                    "the unknown command ZZ")
        g, again = self._answer_probe((self.board, "unknown_command"), frame_request_fast(b"QY"), None,
                                      "the unknown command QY")
        if f.determined and again != got:
            return f.undetermined(f"ZZ answered {got}, QY answered {again}")
        if f.determined:
            f.evidence += f"; QY: {g.evidence.split('-> ')[-1]}"
            self.answers_unknown = got
        return f

    def bad_lrc(self) -> Finding:
        raw = bytearray(self.frame(self.read_code))
        raw[-1] ^= 0x5A
        f, _ = self._answer_probe((self.board, "bad_lrc"), bytes(raw), self.read_code,
                                  f"{self.read_code} with a bad LRC")
        return f

    def unframeable(self) -> list[Finding]:
        garbage = b"\xff\x00\x55"
        f, got = self._answer_probe((self.board, "unframeable"), garbage, None,
                                    "3 bytes that hold no STX")
        self.unframeable_answer = got if f.determined else None
        still, _ = self.ask(self.read_code)
        if still is None:
            f.evidence += f"; afterwards {self.read_code} got no answer"
            f.confidence = LOW
        return [f]

    def _split_kept(self, gap) -> tuple[bool, float]:
        """A read request written in two halves `gap` seconds apart: (answered?, the gap as
        measured: a sleep overshoots on a loaded machine, and the board sees the real gap).
        A try the host stalled (transport/stall.py: the tty layer may have held either half,
        so the board saw another gap) is made again, at most twice."""
        raw = self.frame(self.read_code)
        watch = self.link.stalls

        def attempt():
            self.link.drain()
            m0 = watch.mark()
            self.link._write(raw[:2])
            t1 = self.clock()
            self.pause(gap)
            measured = self.clock() - t1
            ex = self.send(raw[2:], self.read_code, drain=False)
            kept = self.label(ex, self.read_code) == "answer"
            self.link.drain(0.005)
            return kept, measured, watch.between(m0, watch.mark()).total
        (kept, measured, _), _, _ = judge_again(attempt, lambda r: r[2] if r[2] >= STALL_MIN else 0.0)
        return kept, measured

    def inter_byte_timeout(self) -> Finding:
        path = (self.board, "inter_byte_timeout_ms")
        raw = self.frame(self.read_code)
        if not self._split_kept(0.0)[0]:
            return not_determined(path, f"{self.read_code} split in two without a pause got no answer")
        # Double the gap until the board gives up (each dropped try costs only its gap), then
        # bisect; lo and hi are the gaps measured, not the ones asked for.
        lo, ask, steps = 0.0, 0.064, 1
        while True:
            kept, gap = self._split_kept(ask)
            if not kept:
                hi = gap
                break
            lo, ask, steps = max(lo, gap), ask * 2, steps + 1
            if ask > INTER_BYTE_MAX:
                self.inter_byte = INTER_BYTE_MAX
                return not_determined(path, f"still answered with {lo * 1e3:.0f} ms between the "
                                            f"halves: the timeout is longer (or there is none)")
        while hi - lo > 0.002:
            steps += 1
            kept, gap = self._split_kept((lo + hi) / 2)
            if kept:
                lo = max(lo, gap)
            elif gap > lo:
                hi = min(hi, gap)
            else:  # dropped below a gap that was kept: the link jitters more than 2 ms
                break
        ms = int(round((lo + hi) / 2 * 1e3))
        self.inter_byte = ms / 1000
        return Finding(path, ms, f"{self.read_code} ({hexs(raw)}) sent as {hexs(raw[:2])} + pause + "
                                 f"{hexs(raw[2:])}, {steps} pauses bisected: answered after "
                                 f"{lo * 1e3:.1f} ms, dropped after {hi * 1e3:.1f} ms",
                       (f"any value outside {lo * 1e3:.0f}-{hi * 1e3:.0f} ms",))

    def max_frame_len(self) -> Finding:
        """The longest frame, STX through ETX (the LRC after it not counted, as spec/stream.py
        cuts): by an unterminated one the board gives up on (when it answers unframeable input),
        else by an unknown command padded out, answered while short enough (when it answers those)."""
        path = (self.board, "max_frame_len")
        flag = getattr(self, "unframeable_answer", None)
        if flag not in (None, "silence"):
            return self._frame_len_by_giving_up(path, flag)
        if self.answers_unknown not in (None, "silence"):
            return self._frame_len_by_unknown(path, self.answers_unknown)
        return not_determined(path, "the board answers unframeable input and unknown commands with "
                                    "silence, so the length at which it gives up on a frame does not show")

    def _bisect_len(self, refused):
        """(longest length not refused, shortest refused) in 2..FRAME_LEN_MAX, or None."""
        if not refused(FRAME_LEN_MAX):
            return None
        lo, hi = bisect_boundary(2, FRAME_LEN_MAX, lambda n: not refused(n))
        self.pause(self.inter_byte + 0.01)
        return lo, hi

    def _frame_len_by_giving_up(self, path, flag):
        def gives_up(n):  # STX and n-1 letters, no ETX
            ex = self.send(STX_B + b"A" * (n - 1), None, quiet=0.01, again=False,
                           settle=self.inter_byte + 0.01)  # a held partial frame expires first
            return self.label(ex) == flag
        got = self._bisect_len(gives_up)
        if got is None:
            return not_determined(path, f"no {flag} even for {FRAME_LEN_MAX} bytes without ETX")
        lo, hi = got
        return Finding(path, hi, f"STX + 'A' x {hi - 1} (no ETX) answered {flag}; "
                                 f"{lo} bytes were held silently (bisected)",
                       (f"anything but {hi}",))

    def _frame_len_by_unknown(self, path, answer):
        def too_long(n):  # an unknown command n bytes long with its LRC
            ex = self.send(frame_request_fast(b"Z" * (n - 3)), None, quiet=0.01, again=False,
                           settle=self.inter_byte + 0.01)
            return self.label(ex) != answer
        got = self._bisect_len(too_long)
        if got is None:
            return not_determined(path, f"an unknown command {FRAME_LEN_MAX} bytes long still got {answer}")
        lo, _ = got
        return Finding(path, lo - 1, f"an unknown command 'ZZ...' of {lo} bytes (ETX at byte {lo - 2}) "
                                     f"answered {answer}, one of {lo + 1} bytes nothing (bisected)",
                       (f"anything but {lo - 1}",), MEDIUM)

    # --- commands the board has -----------------------------------------------------------------

    def extensions(self) -> list[Finding]:
        per, notes = {}, []
        unknown = self.answers_unknown
        for cmd in self.grammar.commands[self.board].values():
            if not cmd.extension:
                continue
            if cmd.persistent:
                notes.append(f"{cmd.code} not sent (it writes)")
                continue
            values, bad = _refusable(self.grammar, cmd)
            if cmd.request.fields and values is None:
                notes.append(f"{cmd.code} not sent (no harmless request)")
                continue
            raw = self.frame(cmd.code, values or ())
            ex = self.send(raw, cmd.code)
            # a refused setter answers a bare FLAG: judge it as one, not as the setter's 0x30
            got = self.label(ex, None if bad else cmd.code)
            if unknown is not None and got == unknown and got != "0x32":
                per[cmd.code] = False
            elif got == "answer" or (bad and got in ("0x32", "0x30")):
                per[cmd.code] = True
            else:
                notes.append(f"{cmd.code} answered {got} ({hexs(ex.received)})")
                continue
            notes.append(f"{cmd.code}{'(' + bad + ')' if bad else ''} -> {hexs(ex.received, 8)}")
        self.extension_set = per
        path = (self.board, "extensions")
        if not per:
            return [not_determined(path, "no extension command could be sent harmlessly")]
        evidence = "; ".join(notes)
        answered = sorted(c for c, a in per.items() if a)
        refused = sorted(c for c, a in per.items() if not a)
        out = [Finding((self.board, "extension_set"),
                       {"answered": answered, "refused": refused},
                       evidence, setting=False)]
        if answered and refused:
            out.append(Finding((self.board, "extension_commands"), answered,
                               f"answered: {', '.join(answered)}; refused like an unknown command: "
                               f"{', '.join(refused)}", confidence=MEDIUM))
            out.append(not_determined(path, f"the set is mixed: {', '.join(answered)} answered, "
                                            f"{', '.join(refused)} refused"))
        else:
            out.append(Finding(path, bool(answered), evidence,
                               ("false",) if answered else ("true",),
                               confidence=HIGH if len(per) >= 3 else MEDIUM))
        return out

    def binary_words(self) -> list[Finding]:
        out = []
        ext = getattr(self, "extension_set", {})
        for cmd in self.grammar.commands[self.board].values():
            if not isinstance(cmd.reply, BinaryReply) or cmd.request.fields or cmd.persistent:
                continue
            if cmd.extension and not ext.get(cmd.code):
                continue
            d, ex = self.ask(cmd.code)
            if d is None:
                continue
            n = len(d.values)
            self.last_binary = getattr(self, "last_binary", {})
            self.last_binary[cmd.code] = d
            base_n = self.grammar.word_count(cmd)
            if n != base_n:
                out.append(Finding((self.board, "binary_words", cmd.code), n,
                                   f"{cmd.code} -> NUM {2 * n} ({n} words): {hexs(ex.received, 8)}",
                                   (f"{base_n} (the base)",)))
        return out

    def parameters(self) -> list[Finding]:
        path = (self.board, "parameters")
        if self.board == "power":
            d, ex = self.ask("PR")
            if d is None:
                return [not_determined(path, f"PR got no binary answer ({hexs(ex.received)})")]
            table = {i: v for i, v in enumerate(d.values)}
            ev = f"PR ({hexs(self.frame('PR'))}) -> {len(table)} words: {hexs(ex.received, 12)}"
        else:
            table, refused, odd = {}, [], []
            for i in XL_IDS:
                raw = self.frame("XL", (i,))
                ex = self.send(raw, "XL")
                frames = self.frames(ex, "XL")
                d = frames[0] if frames else None
                if self.proper(d, "XL") and "value" in d.fields:
                    table[i] = d.fields["value"]
                elif d is not None and d.kind == "ascii" and not d.payload:
                    refused.append(i)
                else:
                    odd.append(f"XL{i} -> {hexs(ex.received, 8)}")
            ev = (f"XL0..XL{XL_IDS[-1]}: {len(table)} answered ({', '.join(map(str, table))}), "
                  f"{len(refused)} refused" + (f"; {'; '.join(odd[:3])}" if odd else ""))
        out = [Finding(path, table, ev, confidence=HIGH)]
        if self.board == "drive":
            out.append(self.parameter_6(out[0]))
        out.append(not_determined((self.board, "parameter_ranges"),
                                  "ranges show only when a write is refused, and learning writes "
                                  "nothing: each parameter keeps its base range"))
        return out

    # --- disputed readings (PROTOCOL.md §8) ---------------------------------------------------------

    def aa_idle(self) -> list[Finding]:
        d, ex = self.ask("AA")
        if d is None:
            return [not_determined(("drive", "aa_idle_error"), f"AA got {hexs(ex.received)}")]
        f = d.fields
        ev = f"AA ({hexs(self.frame('AA'))}) -> {hexs(ex.received)}"
        out = []
        if f["left_error"] == f["right_error"]:
            v = f["left_error"]
            out.append(Finding(("drive", "aa_idle_error"), v,
                               ev + f": DATA1 = DATA3 = 0x{v:02X}",
                               tuple(f"0x{c:02X}" for c in AA_IDLE_ERRORS if c != v),
                               HIGH if v in AA_IDLE_ERRORS else LOW))
        else:
            out.append(not_determined(("drive", "aa_idle_error"),
                                      f"the wheels differ (0x{f['left_error']:02X}, "
                                      f"0x{f['right_error']:02X}): a motor error is present", ev))
        if f["left_status"] == f["right_status"]:
            out.append(Finding(("drive", "aa_idle_status"), f["left_status"],
                               ev + f": DATA0 = DATA2 = 0x{f['left_status']:02X} (read as found: "
                                    f"servo, run and error bits included)", confidence=MEDIUM))
        else:
            out.append(not_determined(("drive", "aa_idle_status"), "the wheels' status bytes differ", ev))
        return out

    def heading(self) -> list[Finding]:
        """AC1's theta and BV's heading: which unit and form each uses (PROTOCOL.md §8)."""
        ac1, bvp = PLANNED["ac1_theta"], PLANNED["bv_heading"]
        d, ex = self.ask("AC1")
        if d is None:
            return [not_determined(ac1, f"AC1 got {hexs(ex.received)}")]
        text = d.payload[20:30].decode("latin-1").strip()
        try:
            theta = float(text)
        except ValueError:
            return [not_determined(ac1, f"AC1's theta {text!r} is not a number")]
        ev = f"AC1 ({hexs(self.frame('AC1'))}) -> theta {d.payload[20:30].decode('latin-1')!r}"
        # Degrees never exceed 360 and are printed with a decimal: anything else is 0.1 deg.
        tenths = True if (theta > 360 or "." not in text) else None
        bv = None
        if not self.no_motion:
            bd, bex = self.ask("BV", (0, 0))
            bv = bd.fields["heading"] if bd is not None else None
            ev += f"; BV0;0 -> heading {bv}" if bv is not None else f"; BV0;0 -> {hexs(bex.received)}"
        if tenths is None and bv is not None and theta:
            ratio = bv / theta
            if abs(ratio - 100) < 2:
                tenths = False  # only degrees x 100 (BV in 0.01 deg) gives 100
            elif abs(ratio - 1) < 0.05:
                tenths = True   # only 0.1 deg in both gives 1
        if tenths is None:
            tenths, cx_ev = self._heading_by_cx(text)
            ev += cx_ev
        out = []
        alts = ("tenths-decimal", "tenths-integer", "degrees")
        if tenths is None:
            out.append(not_determined(ac1, "AC1's theta fits both units and CX could not set a "
                                           "known heading (servo on?)", ev))
        else:
            value = ("tenths-decimal" if "." in text else "tenths-integer") if tenths else "degrees"
            out.append(Finding(ac1, value, ev, tuple(a for a in alts if a != value)))
        deg = None if tenths is None else (theta / 10 if tenths else theta)
        if self.no_motion:
            out.append(not_determined(bvp, "BV is a motion command; --no-motion given"))
        elif bv is None:
            out.append(not_determined(bvp, "BV0;0 got no 16-byte answer", ev))
        elif not deg:
            out.append(not_determined(bvp, "the heading is 0 or AC1's unit is open: BV's unit "
                                           "does not show", ev))
        else:
            r = bv / deg
            unit = "0.1deg" if abs(r - 10) < 0.5 else "0.01deg" if abs(r - 100) < 2 else None
            if unit is None:
                out.append(not_determined(bvp, f"BV heading {bv} is neither 10x nor 100x "
                                               f"{deg:.1f} deg", ev))
            else:
                out.append(Finding(bvp, unit, ev + f": {bv} / {deg:.1f} deg = {r:.1f}",
                                   ("0.01deg",) if unit == "0.1deg" else ("0.1deg",)))
        return out

    def _heading_by_cx(self, before_text):
        """Set theta to 90.0 deg (CX's own unit, 0.1 deg, is not disputed), read AC1, put it back."""
        d, _ = self.ask("AC1")
        if d is None:
            return None, "; AC1 unreadable for CX"
        x, y = d.payload[0:10].strip(), d.payload[10:20].strip()
        try:
            x10, y10 = int(round(float(x) * 10)), int(round(float(y) * 10))
        except ValueError:
            return None, "; AC1 x/y unreadable"
        try:  # if interrupted before AC1 shows the unit, put theta back as if in degrees
            back_now = int(round(float(before_text) * 10))
        except ValueError:
            return None, "; AC1 theta unreadable"
        self.pending.append(self.frame("CX", (x10, y10, back_now)))
        d2, ex = self.ask("CX", (x10, y10, 900), again=False)
        if d2 is None:
            return None, f"; CX{x10};{y10};900 refused ({hexs(ex.received)})"
        a, _ = self.ask("AC1")
        text = a.payload[20:30].decode("latin-1").strip() if a else ""
        try:
            v = float(text)
        except ValueError:
            v = None
        tenths = True if v is not None and abs(v - 900) < 1 else \
            False if v is not None and abs(v - 90) < 0.2 else None
        before = float(before_text)
        back = int(round(before if tenths else before * 10))
        self.ask("CX", (x10, y10, back), again=False)
        self.pending.clear()
        return tenths, f"; CX{x10};{y10};900 then AC1 theta {text!r}; CX{x10};{y10};{back} put it back"

    def mask_encoding(self) -> Finding:
        """PO/PE masks: decimal digits (manual) or one raw byte value + '0' (vendor host)."""
        path = PLANNED["mask"]
        pi, _ = self.ask("PI")
        pd, _ = self.ask("PD")
        if pi is None or pd is None:
            return not_determined(path, "PI or PD gave no answer to read the masks from")
        cur = {"PO": pi.fields.get("out_bits"), "PE": pd.fields.get("power_status", 0) & 0x3F}
        for code, v in cur.items():
            b = offset_byte(v)
            if v >= 10 and b not in (STX, ETX):
                raw = frame_request_fast(code.encode() + bytes([b]))
                ex = self.send(raw, code)
                got = self.label(ex, code)
                ev = (f"{code} with the current mask {v} as one byte value+'0' ({hexs(raw)}) -> "
                      f"{hexs(ex.received)}: nothing changes under either reading")
                return self._mask_verdict(path, got, ev)
        # Both masks read below 10: their digits are the same in both readings. Set OUT to 10
        # (':' as a byte, a syntax error as decimal), read it, put it back.
        raw = frame_request_fast(b"PO:")
        self.pending.append(self.frame("PO", (cur["PO"],)))
        ex = self.send(raw, "PO", again=False)
        got = self.label(ex, "PO")
        after, _ = self.ask("PI")
        ev = f"PO ':' ({hexs(raw)}) -> {hexs(ex.received)}"
        if after is not None:
            ev += f"; PI out_bits {after.fields.get('out_bits')}"
            if after.fields.get("out_bits") != cur["PO"]:
                self.ask("PO", (cur["PO"],), again=False)  # a digit: the same bytes in both readings
                ev += f"; PO{cur['PO']} put it back"
        self.pending.clear()
        return self._mask_verdict(path, got, ev)

    @staticmethod
    def _mask_verdict(path, got, ev):
        if got == "answer":
            return Finding(path, "byte", ev, ("decimal",))
        if got == "0x31":
            return Finding(path, "decimal", ev, ("byte",))
        return not_determined(path, f"answered {got}", ev)

    def drive_pe(self) -> Finding:
        """PE on the drive port: sent just above its range (256), so a board that has it refuses
        it (0x32) and one that lacks it answers like an unknown command; the relay stays as is."""
        path = PLANNED["drive_pe"]
        raw = frame_request_fast(b"PE256")
        ex = self.send(raw)
        got = self.label(ex)
        ev = f"PE256 ({hexs(raw)}) -> {hexs(ex.received)}"
        if got == self.answers_unknown and got != "0x32":
            return Finding(path, "unknown", ev + ", the unknown-command answer", ("answered",))
        if got == "0x32":
            return Finding(path, "answered", ev + ": understood and refused", ("unknown",))
        if got == "0x30":
            return Finding(path, "answered", ev + ": accepted (the board does not range-check)",
                           ("unknown",), LOW)
        return not_determined(path, f"PE256 answered {got}, not 0x32 nor the unknown-command answer", ev)

    def parameter_6(self, table_finding) -> Finding:
        known = 6 in (table_finding.value or {})
        return Finding(PLANNED["parameter_6"], "known" if known else "unknown",
                       f"XL6 {'answered ' + str(table_finding.value[6]) if known else 'refused'} "
                       f"(from the parameter scan)", ("unknown",) if known else ("known",))

    def fixed_unknowables(self) -> list[Finding]:
        out = []
        if self.board == "drive":
            out.append(not_determined(PLANNED["bv_estop"], "the BV reply under E-stop shows only "
                                      "with the E-stop engaged, which a probe cannot press"))
        else:
            out.append(not_determined(PLANNED["lt"], "LT's bitmask and the vendor's one "
                                      "LED id are the same bytes: only the LEDs show which", ))
        return out


def _cut(data, fixed):
    dec = StreamDecoder("reply")
    dec.expect(fixed)
    return dec.feed(data) + dec.flush()


def _refusable(grammar, cmd):
    """Values for a request the board understands and refuses (one field just above its range),
    so the probe shows whether the command exists without carrying it out. (values, 'field=v')."""
    if not cmd.request.fields:
        return (), ""
    vals = {}
    for f in cmd.request.fields:
        lo = f.lo if f.lo is not None else 0
        vals[f.name] = int(lo) if f.lo is not None else 0
    for f in cmd.request.fields:
        if f.hi is not None and not f.table:
            vals[f.name] = int(f.hi) + 1
            return list(vals.values()), f"{f.name}={int(f.hi) + 1}"
    return None, ""


def learn_serial(board, link, grammar, base, pause=time.sleep, no_motion=False, progress=None,
                 clock=time.monotonic):
    """Run every probe; returns the findings in the order they were made. `pause` and `clock`
    are the time between two halves of a request: a test hands in a simulated clock."""
    p = SerialProber(board, link, grammar, base, pause, no_motion, clock)
    steps = [("response times", p.timing), ("unknown command", p.unknown_command),
             ("bad LRC", p.bad_lrc), ("unframeable input", p.unframeable),
             ("inter-byte timeout", p.inter_byte_timeout), ("longest frame", p.max_frame_len)]
    if board == "power":
        steps += [("extension set", p.extensions), ("binary word counts", p.binary_words),
                  ("parameter table", p.parameters), ("PO/PE mask encoding", p.mask_encoding)]
    else:
        steps += [("parameter table", p.parameters), ("AA idle bytes", p.aa_idle),
                  ("heading units", p.heading), ("PE on the drive port", p.drive_pe)]
    steps.append(("what cannot be probed", p.fixed_unknowables))
    steps.append(("the same requests again", p.same_again))
    findings = []
    try:
        for i, (name, fn) in enumerate(steps):
            if progress:
                progress(name, i, len(steps))
            p.witness.probe = name
            got = named(name, fn)
            findings.extend(got if isinstance(got, list) else [got])
    finally:  # interrupted between setting and putting back (Ctrl-C, a dead link): put it back
        for raw in p.pending:
            try:
                link.exchange(raw, p.timeout + 0.2)
            except OSError:
                pass
    if progress:
        progress("done", len(steps), len(steps))
    return findings


