"""TCP/IP module cases (§6, §8): generated per command of the revision, plus the LEN rule, the
float format, NAK, split and batched requests, the safety of names, and the hazards of a server
built the way the vendor built its own (§8: a 16-token table of 16-byte tokens, one read taken
as one request, LEN never read, an accept loop that sleeps and leaks sockets, a NULL read on a
short request). After every case the module must still answer, on the same connection and on a
new one: a case after which it does not fails, whatever it saw before."""
from __future__ import annotations

import socket
import time

from tetra_conformance.spec import revisions as spec_revisions
from tetra_conformance.spec.exchange import Expect, TcpJudge, Timing
from tetra_conformance.spec.procedures import probe_request, safe_stop
from tetra_conformance.spec.rules import Rule
from tetra_conformance.spec.tcp_module import COMMANDS, NAK, SEPARATOR, WRONG_END_MARKER, rewrite_end
from tetra_conformance.spec.tcp_stream import split_messages

from tetra_conformance.transport.stall import SLACK, doubt

from .case import Case, CaseFailed, CaseSkipped, case_id, check
from .context import stall_doubt
from .links import LinkError, TcpLink

SAFE_PARAMS = {  # values that are valid and harmless on a real robot
    "ODOM": ("1",), "SPEED": ("0.5",), "OUT": ("0",) * 8, "SOUT": ("0", "0"), "MSV": ("tcmap",),
    "NAV": ("tcmap",), "LSV": ("tcloc",), "GO1": ("tcloc",), "LDL": ("tcloc",), "MDL": ("tcmap",),
    "GO2": ("0.0", "0.0", "0.0", "0.0", "0.0", "1.0"), "JOG": ("0.0", "0.0"), "MM": ("0.1", "0.0"),
    "DOC": ("1", "1"),
}
SKIP_ON_HARDWARE = {"SLAM": "starts mapping on a real robot", "KILL": "ends mapping/navigation"}
CHURN = 1200   # connections opened and closed one after another (the vendor's dies near 1000)

# The defects the §8 hazards build in, as the reports name them: every case that shows one
# (and the liveness probe of a new connection) says so, and the reports count it once.
LEN_CAUSE = "LEN is not checked: a request whose LEN is wrong is answered, not refused with NAK"
FEW_PARAMS_CAUSE = "a request with too few parameters is not refused with NAK"
TOKEN_CAUSE = ("requests go into a table of 16 tokens of 16 bytes (§8): names past 15 "
               "characters, or more than 16 tokens, break it")
NEW_CONNECTION_CAUSE = ("a new connection is not answered within the request timeout (an accept "
                        "loop that sleeps, or sockets never closed, §8)")


class _Said(str):
    """A liveness verdict that knows which defect it shows."""

    def __new__(cls, text, cause):
        self = super().__new__(cls, text)
        self.cause = cause
        return self


class TcpContext:
    def __init__(self, link, grammar, profile, reference=None, no_motion=False):
        self.link = link
        self.grammar = grammar
        self.profile = profile
        self.reference = reference
        self.no_motion = no_motion
        self.judge_ = TcpJudge(grammar, profile)
        self.timeout = self.judge_.timeout
        self.wait = self.timeout + SLACK   # how long we listen: a late answer is seen as late
        self.probe = probe_request(grammar, "tcp")[1]
        self.unreachable = None   # why the module is gone, once it is
        self.probe_new = True     # liveness also tries a new connection

    def ask(self, text, expect_answer=True, frames=1, drain=True):
        self._reachable()
        data = text.encode() if isinstance(text, str) else text
        try:
            return self.link.exchange(data, self.wait if expect_answer else 0.3, frames=frames,
                                      drain=drain)
        except OSError as exc:
            raise CaseFailed(f"the connection broke while sending: {exc.strerror or exc}") from None

    def _reachable(self):
        if self.unreachable:
            raise CaseFailed(f"the module is unreachable ({self.unreachable})")

    def judge(self, ex, code, expect: Expect | None = None, params=None):
        """spec.exchange judges: `expect` (default: the `code` response the case asked for; with
        `params`, also the variant and the names they ask for)."""
        v = self.judge_.judge(expect or self.judge_.expect_code(code, params), ex.received,
                              Timing(ex.first_byte, ex.max_gap))
        if not v.ok:
            exc = CaseFailed(f"{code}: " + "; ".join(map(str, v.errors)), v.errors[0].rule)
            exc.exchange, exc.command = ex, code
            exc.in_doubt = stall_doubt(ex, v.errors, self.timeout)
            raise exc
        return v.decoded

    def nak(self, ex, what):
        """The answer must be NAK (§6)."""
        return self.judge(ex, what, Expect("nak", why=what))

    def expect_nak(self, text, what):
        return self.nak(self.ask(text), what)

    def expect_unknown(self, text, what, code):
        """An unknown command: NAK or silence, as the profile says (`[tcp] unknown_command`)."""
        e = self.judge_.expect_unknown(code)
        self.judge(self.ask(text, expect_answer=e.answers), what, e)
        return "NAK" if e.answers else "no answer, as the profile says"

    def request(self, code, *params):
        return self.grammar.encode_request(code, params)

    # --- is the module still there? ------------------------------------------------------------

    def new_link(self):
        return TcpLink(*self.link.addr, watch_peer=False)   # (this link's lookup holds for it)

    def liveness(self, may_drop=False):
        """A probe on this connection and on a new one. -> what is wrong, or None. A module that
        does not answer a new connection is gone: later cases say so instead of timing out.
        `liveness_doubt`: the stall of the host that could explain what is wrong (0.0: sound);
        a verdict in doubt changes nothing for the cases after it."""
        self.liveness_doubt = 0.0
        if self.unreachable:
            return None
        same, same_doubt = None, 0.0
        try:
            ex = self.link.exchange(self.probe, self.wait)
            same, same_doubt = self._unanswered(ex.received, ex.first_byte, ex.waited,
                                                ex.stall_to_first, ex.target_stall)
            if same:
                same += " on the same connection"
        except OSError as exc:
            same = f"the connection broke ({exc.strerror or exc})"
        fresh, fresh_doubt = self._probe_new() if self.probe_new else (None, 0.0)
        if fresh and not same:
            # alive on this connection, not for a new client: said once (an accept loop that
            # stalls would make every later probe wait out its timeout)
            self.liveness_doubt = fresh_doubt
            self.probe_new = bool(fresh_doubt)   # (in doubt: asked again next time)
            return _Said(f"the module does not answer a new connection after this request: {fresh} "
                         + ("" if fresh_doubt else "(later cases probe the open connection only)"),
                         NEW_CONNECTION_CAUSE)
        if fresh:
            self.liveness_doubt = min(same_doubt, fresh_doubt)
            self.unreachable = None if self.liveness_doubt else f"stopped answering: {fresh}"
            try:
                self.link.reconnect()   # the next case may find it back
                self.unreachable = None if self._probe_link() else self.unreachable
            except OSError:
                pass
            return f"the server stopped answering after this request: {same}; {fresh}"
        if same:
            if not may_drop:   # (the runner's supervisor reconnects, and records how it went)
                self.liveness_doubt = same_doubt
                return (f"the module stopped answering on this connection after this request: "
                        f"{same} (a new connection is answered)")
            try:
                self.link.reconnect()   # a connection it may close: a new one, quietly
            except OSError:
                pass
        return None

    def _unanswered(self, received, first_byte, waited, stall, target_stall):
        """(what is wrong, the stall that could explain it) of a probe: its answer must be in
        within the profile's timeout (`first_byte` and `waited` counted from the request, or
        from the connect for a new client)."""
        answered = bool(split_messages(received, "response"))
        if answered and first_byte is not None and first_byte <= self.timeout:
            return None, 0.0
        what = f"no answer to STATUS within {self.timeout * 1e3:.0f} ms"
        if answered:
            return (what + f" (it came after {first_byte * 1e3:.0f} ms)",
                    doubt(stall, measured=(first_byte, self.timeout)))
        return (what + (f" (got {received[:40]!r})" if received else ""),
                doubt(target_stall, silence=(waited, self.timeout)))

    def _probe_link(self):
        try:
            return bool(split_messages(self.link.exchange(self.probe, self.wait).received, "response"))
        except OSError:
            return False

    def _probe_new(self):
        """A new client's probe, answered within the timeout of its connect. -> (what is wrong
        or None, the stall of the host that could explain it)."""
        t0 = time.monotonic()   # a new client's wait counts from its connect
        try:
            link = self.new_link()
        except LinkError as exc:
            return f"a new connection is refused ({exc})", 0.0
        try:
            ex = link.exchange(self.probe, max(0.0, t0 + self.wait - time.monotonic()))
            sent = link.t0 + ex.t_sent   # (the exchange's times count from its start)
            first = sent + ex.first_byte - t0 if ex.first_byte is not None else None
            waited = sent + ex.waited - t0
            what, in_doubt = self._unanswered(ex.received, first, waited, ex.stall_to_first,
                                              ex.target_stall)
            if what:
                return f"a new connection: {what} of connecting", in_doubt
        except OSError as exc:
            return f"a new connection broke ({exc.strerror or exc})", 0.0
        finally:
            link.close()
        return None, 0.0

    def stop_motion(self):
        if self.unreachable:
            return
        for code, params in safe_stop("tcp"):
            try:
                self.link.exchange(self.request(code, *params), 0.3)
            except OSError:
                pass


def _with_liveness(fn, may_drop=False):
    def run(ctx):
        try:
            detail = fn(ctx)
        except CaseFailed as exc:
            dead = ctx.liveness(may_drop)
            if not dead:
                raise
            # (the case's own failure names its defect; what liveness saw is said, not counted)
            # in doubt only when both are: a module gone for sure fails whatever came before
            raise _failed(f"{dead}; before that: {exc}", min(exc.in_doubt, ctx.liveness_doubt),
                          exc.rule, exc.cause) from None
        except CaseSkipped:
            raise
        dead = ctx.liveness(may_drop)
        if dead:
            raise _failed(dead, ctx.liveness_doubt, cause=getattr(dead, "cause", None))
        return detail
    return run


def _failed(detail, in_doubt, rule=None, cause=None):
    exc = CaseFailed(detail, rule, cause)
    exc.in_doubt = in_doubt
    return exc


def tcp_cases(grammar, profile) -> list[Case]:
    out = []

    def add(id_, title, section, fn, level="MUST", motion=False, command=None, revisions=None,
            may_drop=False, live=True, cause=""):
        """live: the case expects silence, an error or NAK, or may hurt a server: the module
        must answer afterwards (a case that judges an answer has seen it alive already)."""
        revisions = tuple(revisions or spec_revisions.NAMES)  # every revision there is, read now
        out.append(Case(case_id(f"TCP-{id_}", revisions), title + (" [moves the robot]" if motion else ""),
                        section, level, "tcp", _with_liveness(fn, may_drop) if live else fn,
                        motion=motion, command=command, revisions=revisions, cause=cause))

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
            e = ctx.judge_.expect_code(cmd.code, params)
            d = ctx.judge(ctx.ask(req, expect_answer=e.answers), cmd.code, e)
            if e.what == "kill":
                return "the unframed KILL text"
            if not e.answers:
                return f"no answer, as declared ({e.why})"
            return f"{d.command} {d.fields}"
        add(f"{cmd.code}-001", f"{cmd.code}: a valid request gets the declared answer", "§6", valid,
            motion=cmd.motion, command=cmd.code, revisions=cmd.revisions,
            live=cmd.answers != "framed" or cmd.code in profile.tcp_silent())

        if cmd.params:
            def bad_len(ctx, cmd=cmd, params=params):
                req = ctx.grammar.encode_request(cmd.code, params).decode().split(",")
                req[1] = str(int(req[1]) + 3)
                ctx.expect_nak(",".join(req), f"{cmd.code} with a wrong LEN")
                return "NAK"
            add(f"{cmd.code}-002", f"{cmd.code}: a request whose LEN is wrong gets NAK", "§6", bad_len,
                command=cmd.code, revisions=cmd.revisions, cause=LEN_CAUSE)

            def too_few(ctx, cmd=cmd, params=params):
                short = list(params[:-1])   # one parameter short, LEN counting what is there
                req = ",".join(["DS", str(2 + len(short)), str(cmd.mod), cmd.code, *short, "XX"])
                ctx.expect_nak(req, f"{cmd.code} with {len(short)} of {len(cmd.params)} parameter(s)")
                return "NAK, and the module answers on"
            add(f"{cmd.code}-003", f"{cmd.code}: a request with too few parameters gets NAK, and the "
                f"module lives on", "§6, §8", too_few, command=cmd.code, revisions=cmd.revisions,
                cause=FEW_PARAMS_CAUSE)

    for cmd in COMMANDS:  # commands of another revision are unknown here: never a crash
        if cmd.code in grammar.commands:
            continue
        others = tuple(r for r in spec_revisions.NAMES if r not in cmd.revisions)

        def lacking(ctx, cmd=cmd):
            req = ",".join(["DS", str(2 + len(SAFE_PARAMS.get(cmd.code, ()))), str(cmd.mod), cmd.code,
                            *SAFE_PARAMS.get(cmd.code, ()), "XX"])
            return ctx.expect_unknown(req, f"{cmd.code} (not in revision {ctx.grammar.revision})", cmd.code)
        add(f"{cmd.code}-UNK", f"{cmd.code}: a command this revision lacks is an unknown command "
            f"(NAK or silence per the profile), never a crash", "§6, §7", lacking, command=cmd.code,
            revisions=others)

    def status_len_and_floats(ctx):
        for code in ("STATUS", "AMCL", "SPEED", "DATA"):
            req = ctx.request(code, *SAFE_PARAMS.get(code, ()))
            d = ctx.judge(ctx.ask(req), code)  # judge checks LEN and three-decimal floats
        return "LEN matches the fields; floats have three decimals"
    add("LEN-001", "responses carry the right LEN and three-decimal floats", "§6", status_len_and_floats,
        live=False)

    def nak(ctx):
        good = ctx.request("STATUS")
        ctx.nak(ctx.ask(b"X" + good[1:]), "a wrong start marker")
        return "NAK for a wrong start marker"
    add("NAK-001", "a request with a wrong start marker gets NAK", "§6", nak)

    def nak_end(ctx):
        ctx.expect_nak(rewrite_end(ctx.request("STATUS"), WRONG_END_MARKER),
                       "wrong end marker (DS,2,1,STATUS,YY)")
        return "NAK for a wrong end marker, not a request held open"
    add("NAK-002", "a request with a wrong end marker gets NAK, it is not held open", "§8", nak_end)

    def nak_unended(ctx):
        ctx.expect_nak(rewrite_end(ctx.request("STATUS"), SEPARATOR),
                       "a request that never ends (no end marker)")
        return "NAK for a request that never ends"
    add("NAK-003", "a request that never ends is closed out with NAK within the timeout", "§8",
        nak_unended, level="SHOULD")

    def len_rule(deltas, what):
        def run(ctx):
            for n in deltas:
                ctx.expect_nak(f"DS,{n},1,STATUS,XX", f"STATUS with LEN {n} ({what})")
            return f"NAK for LEN {', '.join(map(str, deltas))}"
        return run
    add("LEN-002", "a LEN larger than the fields gets NAK", "§6", len_rule((3, 7), "too large"),
        cause=LEN_CAUSE)
    add("LEN-003", "a LEN smaller than the fields gets NAK", "§6", len_rule((1, 0), "too small"),
        cause=LEN_CAUSE)
    add("LEN-004", "a negative or huge LEN gets NAK", "§6", len_rule((-2, 99999), "out of range"),
        cause=LEN_CAUSE)

    def unknown(ctx):
        for code, mod in (("FOO", 1), ("ZZTOP", 2)):
            req = f"DS,2,{mod},{code},XX"
            got = ctx.expect_unknown(req, f"unknown command {req}", code)
        return got
    add("UNK-001", "an unknown command gets NAK or silence, as the profile says, never a crash",
        "§6, §7", unknown)

    def odom_variants(ctx):
        for p in ("1", "2"):
            ctx.judge(ctx.ask(ctx.request("ODOM", p)), "ODOM", params=(p,))
        return "ODOM,1 answers the odometry, ODOM,2 the velocities"
    add("ODOM-VAR", "ODOM answers the variant its parameter asks for", "§6", odom_variants,
        command="ODOM", live=False)

    def many_tokens(ctx):
        zeros = ",".join(["0"] * 16)   # OUT with 16 outputs: 20 tokens
        ctx.expect_nak(f"DS,18,2,OUT,{zeros},XX", "OUT with 16 values (20 tokens)")
        return "NAK for a request of 20 tokens"
    add("TOK-001", "a request of more than 16 tokens gets NAK, and the module lives on", "§8",
        many_tokens, cause=TOKEN_CAUSE)

    def long_token(ctx):
        name = "tcloc_abcdefghijkl"   # 18 characters: past the vendor's 15-character slots
        ex = ctx.ask(ctx.request("LSV", name))
        if ex.received.strip() == NAK:
            return f"a {len(name)}-character name is refused with NAK"
        ctx.judge(ex, "LSV", params=(name,))   # the answer gives the name back: intact
        d = ctx.judge(ctx.ask(ctx.request("LOCLIST")), "LOCLIST")
        names = d.fields.get("locations", [])
        check(name in names, f"LOCLIST lists {names} after LSV {name}: the saved name is not intact")
        if "LDL" in ctx.grammar.commands:
            ctx.ask(f"DS,3,2,LDL,{name},XX")
        return f"a {len(name)}-character name is saved and listed intact"
    add("TOK-002", "a name longer than 15 characters comes back intact or is refused, never cut",
        "§8", long_token, cause=TOKEN_CAUSE)

    def split_pause(ctx):
        for pause in (0.02, 0.3):
            ctx._reachable()
            ctx.link.drain()
            ctx.link._write(ctx.probe[:7])
            ctx.link.pause(pause)
            ex = ctx.ask(ctx.probe[7:], drain=False)
            check(ex.received.strip() != NAK and not ex.received.startswith(NAK),
                  f"DS,2,1 | {pause * 1e3:.0f} ms | STATUS,XX: answered {ex.received[:40]!r}: "
                  f"each segment was read as a request of its own")
            ctx.judge(ex, "STATUS")
        return "a request in two segments 20 ms and 300 ms apart is answered once"
    add("SPL-003", "a request split over two TCP segments with a 20-300 ms pause is answered once",
        "§8", split_pause)

    def big(ctx):
        name = "n" * 4200
        ex = ctx.ask(ctx.request("LSV", name))
        check(not ex.received or ex.received.strip() == NAK,
              f"a 4,200-character name: expected NAK or the connection closed, got {ex.received[:60]!r}")
        return "a request of more than 4 KB is refused, and the module lives on"
    add("BIG-001", "a request of more than 4096 bytes is refused (NAK or a closed connection), and "
        "the module lives on", "§8", big, may_drop=True)

    def churn(ctx):
        ctx._reachable()
        t0 = time.monotonic()
        for i in range(CHURN):
            try:
                s = socket.create_connection(ctx.link.addr, timeout=ctx.timeout)
            except OSError as exc:
                raise CaseFailed(f"connection {i + 1} of {CHURN} refused: {exc.strerror or exc}") from None
            s.close()
        fresh, in_doubt = ctx._probe_new()
        if fresh:
            raise _failed(f"after {CHURN} connections opened and closed: {fresh}", in_doubt)
        return f"{CHURN} connections opened and closed in {time.monotonic() - t0:.1f} s; the module answers on"
    add("CON-001", f"{CHURN} connections opened and closed one after another: the module still "
        f"answers, and answers a new connection within the timeout", "§8", churn,
        cause=NEW_CONNECTION_CAUSE)

    def split(ctx):
        req = ctx.probe
        ctx.link.drain()
        for i in range(0, len(req) - 1):
            ctx.link._write(req[i:i + 1])
            time.sleep(0.001)
        d = ctx.judge(ctx.ask(req[-1:], drain=False), "STATUS")
        return "a request sent byte by byte was answered"
    add("SPL-001", "a request split across writes is answered", "§6", split, live=False)

    def batched(ctx):
        ex = ctx.ask(ctx.request("STATUS") * 5, frames=5)
        msgs = split_messages(ex.received, "response")
        check(len(msgs) == 5, f"five requests in one write: {len(msgs)} answer(s)")
        return "five requests in one write, five answers"
    add("SPL-002", "several requests in one write are all answered", "§6", batched, live=False)

    def unanswered(ctx):
        for i in range(6):
            ctx.judge(ctx.ask(ctx.request("STATUS")), "STATUS")
        return "six STATUS requests, six answers"
    add("ANS-001", "every request that answers is answered, every time", "§6", unanswered, live=False)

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
