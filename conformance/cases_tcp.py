"""TCP/IP module cases (§6): generated per command of the revision, plus the LEN rule, the float
format, NAK, split and batched requests, and the safety of names."""
from __future__ import annotations

import time

from tetra_conformance.spec import ALL_REVISIONS
from tetra_conformance.spec.tcp_module import KILL_TEXT, NAK

from .case import Case, CaseSkipped, case_id, check

SAFE_PARAMS = {  # values that are valid and harmless on a real robot
    "ODOM": ("1",), "SPEED": ("0.5",), "OUT": ("0",) * 8, "SOUT": ("0", "0"), "MSV": ("tcmap",),
    "NAV": ("tcmap",), "LSV": ("tcloc",), "GO1": ("tcloc",), "LDL": ("tcloc",), "MDL": ("tcmap",),
    "GO2": ("0.0", "0.0", "0.0", "0.0", "0.0", "1.0"), "JOG": ("0.0", "0.0"), "MM": ("0.1", "0.0"),
    "DOC": ("1", "1"),
}
SKIP_ON_HARDWARE = {"SLAM": "starts mapping on a real robot", "KILL": "ends mapping/navigation"}


class TcpContext:
    def __init__(self, link, grammar, profile, reference=None, no_motion=False):
        self.link = link
        self.grammar = grammar
        self.profile = profile
        self.reference = reference
        self.no_motion = no_motion
        self.timeout = profile.get("tcp", "request_timeout_ms", 1000) / 1000

    def ask(self, text, expect_answer=True, frames=1, drain=True):
        ex = self.link.exchange(text.encode() if isinstance(text, str) else text,
                                self.timeout if expect_answer else 0.3, frames=frames, drain=drain)
        return ex

    def judge(self, ex, code):
        check(ex.received, f"{code}: no answer within {self.timeout * 1e3:.0f} ms")
        check(ex.max_gap <= 0.05, f"{code}: the answer came in pieces {ex.max_gap * 1e3:.0f} ms apart")
        msgs = self.grammar.split(ex.received)
        check(len(msgs) == 1, f"{code}: expected one answer, got {ex.received[:120]!r}")
        d = self.grammar.decode(msgs[0])
        check(d.kind == "response" and d.command == code,
              f"{code}: expected a {code} response, got {msgs[0][:80]!r}")
        check(not d.errors, f"{code}: {msgs[0][:80]!r}: " + "; ".join(d.errors))
        return d

    def stop_motion(self):
        for text in ("DS,2,2,GOCXL,XX",):
            try:
                self.link.exchange(text.encode(), 0.3)
            except OSError:
                pass


def tcp_cases(grammar, profile) -> list[Case]:
    out = []

    def add(id_, title, section, fn, level="MUST", motion=False, command=None, revisions=None):
        revisions = tuple(revisions or ALL_REVISIONS)
        out.append(Case(case_id(f"TCP-{id_}", revisions), title + (" [moves the robot]" if motion else ""),
                        section, level, "tcp", fn, motion=motion, command=command, revisions=revisions))

    for cmd in grammar.commands.values():
        params = SAFE_PARAMS.get(cmd.code, ())

        def valid(ctx, cmd=cmd, params=params):
            if cmd.code in SKIP_ON_HARDWARE and ctx.reference is None:
                raise CaseSkipped(SKIP_ON_HARDWARE[cmd.code])
            if cmd.code in ("GO1",):
                ctx.judge(ctx.ask("DS,3,2,LSV,tcloc,XX"), "LSV")
            if cmd.code in ("NAV", "MDL"):
                ctx.ask("DS,3,2,MSV,tcmap,XX", expect_answer=False)
            req = ctx.grammar.encode_request(cmd.code, params)
            if cmd.answers == "kill-text":
                ex = ctx.ask(req)
                check(ex.received == KILL_TEXT.encode(),
                      f"KILL: expected the unframed text {KILL_TEXT!r}, got {ex.received[:80]!r}")
                return "the unframed KILL text"
            if cmd.answers == "none":
                ex = ctx.ask(req, expect_answer=False)
                check(not ex.received, f"{cmd.code} answers nothing (§6), got {ex.received[:80]!r}")
                return "no answer, as declared"
            d = ctx.judge(ctx.ask(req), cmd.code)
            return f"{d.command} {d.fields}"
        add(f"{cmd.code}-001", f"{cmd.code}: a valid request gets the declared answer", "§6", valid,
            motion=cmd.motion, command=cmd.code, revisions=cmd.revisions)

        if cmd.params:
            def bad_len(ctx, cmd=cmd, params=params):
                req = ctx.grammar.encode_request(cmd.code, params).decode().split(",")
                req[1] = str(int(req[1]) + 3)
                ex = ctx.ask(",".join(req))
                check(ex.received.strip() == NAK, f"{cmd.code} with a wrong LEN: expected NAK, got "
                                                  f"{ex.received[:80]!r}")
                return "NAK"
            add(f"{cmd.code}-002", f"{cmd.code}: a request whose LEN is wrong gets NAK", "§6", bad_len,
                command=cmd.code, revisions=cmd.revisions)

    def status_len_and_floats(ctx):
        for code, req in (("STATUS", "DS,2,1,STATUS,XX"), ("AMCL", "DS,2,1,AMCL,XX"),
                          ("SPEED", "DS,3,2,SPEED,0.5,XX"), ("DATA", "DS,2,1,DATA,XX")):
            d = ctx.judge(ctx.ask(req), code)  # judge checks LEN and three-decimal floats
        return "LEN matches the fields; floats have three decimals"
    add("LEN-001", "responses carry the right LEN and three-decimal floats", "§6", status_len_and_floats)

    def nak(ctx):
        ex = ctx.ask("XS,2,1,STATUS,XX")
        check(ex.received.strip() == NAK, f"wrong start marker: expected NAK, got {ex.received[:80]!r}")
        ex = ctx.ask("DS,2,1,STATUS,YY,XX")
        return "NAK for a wrong start marker"
    add("NAK-001", "a request with a wrong start marker gets NAK", "§6", nak)

    def split(ctx):
        req = b"DS,2,1,STATUS,XX"
        ctx.link.drain()
        for i in range(0, len(req) - 1):
            ctx.link._write(req[i:i + 1])
            time.sleep(0.001)
        d = ctx.judge(ctx.ask(req[-1:], drain=False), "STATUS")
        return "a request sent byte by byte was answered"
    add("SPL-001", "a request split across writes is answered", "§6", split)

    def batched(ctx):
        ex = ctx.ask(b"DS,2,1,STATUS,XX" * 5, frames=5)
        msgs = ctx.grammar.split(ex.received)
        check(len(msgs) == 5, f"five requests in one write: {len(msgs)} answer(s)")
        return "five requests in one write, five answers"
    add("SPL-002", "several requests in one write are all answered", "§6", batched)

    def unanswered(ctx):
        for i in range(6):
            ctx.judge(ctx.ask("DS,2,1,STATUS,XX"), "STATUS")
        return "six STATUS requests, six answers"
    add("ANS-001", "every request that answers is answered, every time", "§6", unanswered)

    def long_name(ctx):
        name = "m" * 40
        ctx.ask(f"DS,3,2,MSV,{name},XX", expect_answer=False)
        d = ctx.judge(ctx.ask("DS,2,1,MAPLIST,XX"), "MAPLIST")
        ctx.ask(f"DS,3,2,MDL,{name},XX") if "MDL" in ctx.grammar.commands else None
        return "a 40-character map name is handled"
    add("SAF-001", "a long (40-character) field is handled without dropping the client", "§6", long_name)

    def bad_name(ctx):
        ex = ctx.ask("DS,3,2,LSV,../evil,XX")
        check(ex.received.strip() == NAK, f"LSV ../evil: expected NAK, got {ex.received[:80]!r}")
        return "a path-like name is refused"
    add("SAF-002", "a path-like location name is refused", "§6 (LSV)", bad_name, level="SHOULD")
    return out
