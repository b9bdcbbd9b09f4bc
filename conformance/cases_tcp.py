"""TCP/IP module cases (§6): generated per command of the revision, plus the LEN rule, the float
format, NAK, split and batched requests, and the safety of names."""
from __future__ import annotations

import time

from tetra_conformance.spec import revisions as spec_revisions
from tetra_conformance.spec.exchange import Expect, TcpJudge, Timing
from tetra_conformance.spec.procedures import probe_request, safe_stop
from tetra_conformance.spec.tcp_stream import split_messages

from .case import Case, CaseSkipped, case_id, check

SAFE_PARAMS = {  # values that are valid and harmless on a real robot
    "ODOM": ("1",), "SPEED": ("0.5",), "OUT": ("0",) * 8, "SOUT": ("0", "0"), "MSV": ("tcmap",),
    "NAV": ("tcmap",), "LSV": ("tcloc",), "GO1": ("tcloc",), "LDL": ("tcloc",), "MDL": ("tcmap",),
    "GO2": ("0.0", "0.0", "0.0", "0.0", "0.0", "1.0"), "JOG": ("0.0", "0.0"), "MM": ("0.1", "0.0"),
    "DOC": ("1",),
}
SKIP_ON_HARDWARE = {"SLAM": "starts mapping on a real robot", "KILL": "ends mapping/navigation"}


class TcpContext:
    def __init__(self, link, grammar, profile, reference=None, no_motion=False):
        self.link = link
        self.grammar = grammar
        self.profile = profile
        self.reference = reference
        self.no_motion = no_motion
        self.judge_ = TcpJudge(grammar, profile)
        self.timeout = self.judge_.timeout

    def ask(self, text, expect_answer=True, frames=1, drain=True):
        ex = self.link.exchange(text.encode() if isinstance(text, str) else text,
                                self.timeout if expect_answer else 0.3, frames=frames, drain=drain)
        return ex

    def judge(self, ex, code, expect: Expect | None = None):
        """spec.exchange judges: `expect` (default: the `code` response the case asked for)."""
        v = self.judge_.judge(expect or self.judge_.expect_code(code), ex.received,
                              Timing(ex.first_byte, ex.max_gap))
        check(v.ok, f"{code}: " + "; ".join(v.errors))
        return v.decoded

    def nak(self, ex, what):
        """The answer must be NAK (§6)."""
        return self.judge(ex, what, Expect("nak", why=what))

    def request(self, code, *params):
        return self.grammar.encode_request(code, params)

    def stop_motion(self):
        for code, params in safe_stop("tcp"):
            try:
                self.link.exchange(self.request(code, *params), 0.3)
            except OSError:
                pass


def tcp_cases(grammar, profile) -> list[Case]:
    out = []

    def add(id_, title, section, fn, level="MUST", motion=False, command=None, revisions=None):
        revisions = tuple(revisions or spec_revisions.NAMES)  # every revision there is, read now
        out.append(Case(case_id(f"TCP-{id_}", revisions), title + (" [moves the robot]" if motion else ""),
                        section, level, "tcp", fn, motion=motion, command=command, revisions=revisions))

    for cmd in grammar.commands.values():
        params = SAFE_PARAMS.get(cmd.code, ())

        def valid(ctx, cmd=cmd, params=params):
            if cmd.code in SKIP_ON_HARDWARE and ctx.reference is None:
                raise CaseSkipped(SKIP_ON_HARDWARE[cmd.code])
            if cmd.code in ("GO1",):
                ctx.judge(ctx.ask(ctx.request("LSV", *SAFE_PARAMS["LSV"])), "LSV")
            if cmd.code in ("NAV", "MDL"):
                ctx.ask(ctx.request("MSV", *SAFE_PARAMS["MSV"]), expect_answer=False)
            req = ctx.grammar.encode_request(cmd.code, params)
            if cmd.answers == "kill-text":
                ctx.judge(ctx.ask(req), cmd.code)
                return "the unframed KILL text"
            if cmd.answers == "none":
                ctx.judge(ctx.ask(req, expect_answer=False), cmd.code)
                return "no answer, as declared"
            d = ctx.judge(ctx.ask(req), cmd.code)
            return f"{d.command} {d.fields}"
        add(f"{cmd.code}-001", f"{cmd.code}: a valid request gets the declared answer", "§6", valid,
            motion=cmd.motion, command=cmd.code, revisions=cmd.revisions)

        if cmd.params:
            def bad_len(ctx, cmd=cmd, params=params):
                req = ctx.grammar.encode_request(cmd.code, params).decode().split(",")
                req[1] = str(int(req[1]) + 3)
                ctx.nak(ctx.ask(",".join(req)), f"{cmd.code} with a wrong LEN")
                return "NAK"
            add(f"{cmd.code}-002", f"{cmd.code}: a request whose LEN is wrong gets NAK", "§6", bad_len,
                command=cmd.code, revisions=cmd.revisions)

    def status_len_and_floats(ctx):
        for code in ("STATUS", "AMCL", "SPEED", "DATA"):
            req = ctx.request(code, *SAFE_PARAMS.get(code, ()))
            d = ctx.judge(ctx.ask(req), code)  # judge checks LEN and three-decimal floats
        return "LEN matches the fields; floats have three decimals"
    add("LEN-001", "responses carry the right LEN and three-decimal floats", "§6", status_len_and_floats)

    def nak(ctx):
        good = ctx.request("STATUS")
        ctx.nak(ctx.ask(b"X" + good[1:]), "a wrong start marker")
        return "NAK for a wrong start marker"
    add("NAK-001", "a request with a wrong start marker gets NAK", "§6", nak)

    def split(ctx):
        req = probe_request(ctx.grammar, "tcp")[1]
        ctx.link.drain()
        for i in range(0, len(req) - 1):
            ctx.link._write(req[i:i + 1])
            time.sleep(0.001)
        d = ctx.judge(ctx.ask(req[-1:], drain=False), "STATUS")
        return "a request sent byte by byte was answered"
    add("SPL-001", "a request split across writes is answered", "§6", split)

    def batched(ctx):
        ex = ctx.ask(ctx.request("STATUS") * 5, frames=5)
        msgs = split_messages(ex.received, "response")
        check(len(msgs) == 5, f"five requests in one write: {len(msgs)} answer(s)")
        return "five requests in one write, five answers"
    add("SPL-002", "several requests in one write are all answered", "§6", batched)

    def unanswered(ctx):
        for i in range(6):
            ctx.judge(ctx.ask(ctx.request("STATUS")), "STATUS")
        return "six STATUS requests, six answers"
    add("ANS-001", "every request that answers is answered, every time", "§6", unanswered)

    def long_name(ctx):
        name = "m" * 40
        ctx.ask(ctx.request("MSV", name), expect_answer=False)
        d = ctx.judge(ctx.ask(ctx.request("MAPLIST")), "MAPLIST")
        ctx.ask(ctx.request("MDL", name)) if "MDL" in ctx.grammar.commands else None
        return "a 40-character map name is handled"
    add("SAF-001", "a long (40-character) field is handled without dropping the client", "§6", long_name)

    def bad_name(ctx):
        ctx.nak(ctx.ask(ctx.request("LSV", "../evil")), "LSV ../evil")
        return "a path-like name is refused"
    add("SAF-002", "a path-like location name is refused", "§6 (LSV)", bad_name, level="SHOULD")
    return out
