"""Checking a client: watch what a host program sends a reference board and name every frame
that the grammar rejects or that breaks the protocol's rules of use.

Rules (each a MUST): the frame decodes (LRC, field syntax, ranges, a command the profile has);
no velocity command before velocity mode (§5: the robot would silently not move); every PW is
followed by PF before the end (§4: the vendor host always sends PF); no request before the
previous answer arrived (§1: one request, one response); no request with an answer left unread;
the rules of use of client_rules.py. Every violation says how it was observed (`observed`): the
frame's bytes, the order of the frames, or what the link showed (link_evidence.py); a rule the
link cannot show is listed as not checked, never guessed.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.exchange import SerialJudge
from tetra_conformance.spec.procedures import SETUP
from tetra_conformance.spec.rules import Rule, first_rule
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage

from .client_rules import UseRules
from .link_evidence import HOW, Evidence, LinkEvidence


# Each rule's level and the one-line fix an integrator reads beside the frame.
RULE_HELP = {
    Rule.MALFORMED: ("MUST", "frame every request as STX, command, fields, ETX, LRC and write each "
                             "field as its type says (`tetra-conform spec CMD`)"),
    Rule.STRAY_BYTES: ("MUST", "send nothing between frames"),
    Rule.BAD_LRC: ("MUST", "send the XOR of the bytes after STX up to ETX as the LRC (§2.1)"),
    Rule.OUT_OF_RANGE: ("MUST", "keep every value in its declared range (`tetra-conform spec CMD`)"),
    Rule.UNKNOWN_COMMAND: ("MUST", "send only commands this profile has (`tetra-conform spec`)"),
    Rule.ONE_REQUEST_AT_A_TIME: ("MUST", "wait for the answer (or the response timeout) before the next request"),
    Rule.VELOCITY_BEFORE_MODE: ("MUST", "send CZ11 before BE or BV"),
    Rule.PW_WITHOUT_PF: ("MUST", "send PF after the last PW"),
    Rule.CLIENT_EXIT: ("MUST", "the client must exit 0: a crash at start is not a pass"),
    Rule.NO_FRAME: ("MUST", "the client sent nothing: check it opens the port it was given ({port})"),
    Rule.CLIENT_TIMEOUT: ("MUST", "the client must finish within --timeout"),
    # the rules of use (client_rules.py)
    "servo-off-command-while-servo-on": ("MUST", "send DB00 (servo off) before CX or XD"),
    "mask-encoding": ("MUST", "write the mask as this profile parses it (`tetra-conform spec PO`)"),
    "reply-left-unread": ("MUST", "read the whole answer before sending the next request"),
}


def frame_rule(d) -> Rule:
    """The rule of a frame the grammar rejects, named as replay names it for the same bytes."""
    if not getattr(d, "lrc_ok", True):
        return Rule.BAD_LRC
    named = (Rule.UNKNOWN_COMMAND, Rule.OUT_OF_RANGE) if getattr(d, "syntax_ok", True) else (Rule.UNKNOWN_COMMAND,)
    return first_rule(d.errors, named, Rule.MALFORMED)


def rule_help(rule):
    return RULE_HELP.get(rule, ("MUST", ""))


# How a violation that is not about the link was observed (link_evidence.HOW has the rest).
OBSERVED = {
    "frame": "the bytes of this frame as the board read them, decoded by the grammar",
    "order": "the frames the client sent before this one",
    "end-of-run": "the frames the client sent until it stopped",
}
FRAME, ORDER, END = (Evidence(k, v) for k, v in OBSERVED.items())

# What each rule that depends on the link observes, and on which links (the report's `checks`).
LINK_RULES = {
    Rule.ONE_REQUEST_AT_A_TIME: "the order of the client's bytes and the board's answers: a request "
                                "in the same read as the end of the one before it (any link), or "
                                "waiting in the board's input queue when the answer was written "
                                "(a pty)",
    Rule.REPLY_LEFT_UNREAD: "the client's input queue (FIONREAD on the pty's slave) when the "
                            "request's first byte reached the board",
}


@dataclass
class Violation:
    time: float
    rule: Rule
    frame: str
    detail: str
    level: str = "MUST"
    observed: Evidence = FRAME

    @property
    def fix(self):
        return rule_help(self.rule)[1]

    def to_json(self):
        return {"rule": self.rule, "level": self.level, "t": round(self.time, 6),
                "frame": self.frame, "detail": self.detail, "fix": self.fix,
                "observed": self.observed.to_json()}


class ClientChecker:
    """Feed it what the board read and wrote: `observe(t, "rx" | "tx", data, link=LinkSample)`;
    `link` is what the transport showed of the link (reference_impl/pty_queues.py), None where
    it shows nothing. `link_name` says in the report what the link was where it could not show
    the client's input queue."""

    def __init__(self, board, grammar, link_name="this link"):
        self.board = board
        self.grammar = grammar
        self.link_name = link_name
        self.rules = UseRules(board, grammar)  # rules of use (conformance/client_rules.py)
        self.judge = SerialJudge(grammar, board, grammar.profile)  # which requests are owed an answer
        self.evidence = LinkEvidence(self.judge.timeout)
        self.dec = StreamDecoder("request")
        self.enabled = {c.code for c in grammar.enabled(board)}
        self.violations: list[Violation] = []
        self.frames = 0
        self.velocity_mode = False
        self.pending_pw = None
        self.t0 = None

    def observe(self, t, direction, data, peer=None, link=None):
        self.t0 = t if self.t0 is None else self.t0
        if direction == "tx":
            self.evidence.wrote(t, data, link)
            return
        self.evidence.read(t, data, link)
        for ev in self.dec.feed(data, t):
            if isinstance(ev, FramingError):  # the rule ids replay gives the same bytes
                self._add(t, Rule.STRAY_BYTES if ev.rule is Rule.STRAY_BYTES else Rule.MALFORMED,
                          ev.raw, ev.reason)
                continue
            self.frames += 1
            self._frame(t, ev)

    def _frame(self, t, ev):
        raw = ev.raw
        d = self.grammar.decode(raw, self.board)
        early, unread = self.evidence.request(ev.offset, ev.offset + len(raw), d.command or "?",
                                              self.judge.expected_for(d).answers)
        if early:
            self._add(t, Rule.ONE_REQUEST_AT_A_TIME, raw, early.detail, observed=early)
        if unread:
            self._add(t, Rule.REPLY_LEFT_UNREAD, raw, unread.detail, observed=unread)
        found = self.rules.request(t, raw, d)
        for f in found:
            self._add(t, f.rule.id, raw, f.detail, f.rule.level,
                      observed=FRAME if f.explains else ORDER)
        if any(f.explains for f in found):
            return  # the rule said why the grammar rejects it: one report per frame
        if d.errors:
            self._add(t, frame_rule(d), raw, "; ".join(d.errors))
            return
        if d.command not in self.enabled:
            self._add(t, Rule.UNKNOWN_COMMAND, raw, f"{d.command} is not a command of this profile")
            return
        mode_code, mode_values = SETUP["velocity_mode"]
        if d.command == mode_code:
            self.velocity_mode = d.values == mode_values
        elif "velocity_mode" in self.grammar.lookup(d.command, self.board).requires \
                and not self.velocity_mode and any(d.values):
            self._add(t, Rule.VELOCITY_BEFORE_MODE, raw,
                      f"{d.command} before CZ11: the board is in position mode and will not move (§5)",
                      observed=ORDER)
        elif d.command == "PW":
            self.pending_pw = (t, raw)
        elif d.command == "PF":
            self.pending_pw = None

    def _add(self, t, rule, raw, detail, level="MUST", observed=FRAME):
        self.violations.append(Violation(t - (self.t0 or t), rule, raw.hex(" "), detail, level,
                                         observed))

    def finish(self, report_path=None, client=None):
        """client: what became of the client program ({"exit": code, "timed_out": bool}), for
        the report; its failures are the caller's (`client_failures`)."""
        if self.pending_pw is not None:
            t, raw = self.pending_pw
            self._add(t, Rule.PW_WITHOUT_PF, raw, "PW was never followed by PF: lost at power off (§4)",
                      observed=END)
            self.pending_pw = None
        if report_path:
            with open(report_path, "w") as fh:
                json.dump(self.to_json(client), fh, indent=1)

    def to_json(self, client=None):
        out = {"board": self.board, "frames": self.frames,
               "violations": [v.to_json() for v in self.violations],
               "checks": self.checks(),
               "how_observed": {**OBSERVED, **HOW},  # what each violation's observed.how means
               "not_checked": [c["rule"] + ": " + c["detail"] for c in self.checks()
                               if c["status"] in ("not checked", "partly checked")]}
        if client is not None:
            out["client"] = client
            out["client_failures"] = [{"rule": r, "level": rule_help(r)[0], "detail": d,
                                       "fix": rule_help(r)[1]} for r, d in client_failures(self, client)]
        return out

    def checks(self) -> list[dict]:
        """For each rule that depends on the link: checked, not checked (on this link), or
        nothing to check, and what it observed or why not."""
        out = [{"rule": Rule.ONE_REQUEST_AT_A_TIME, "status": "checked",
                "detail": LINK_RULES[Rule.ONE_REQUEST_AT_A_TIME]}]
        ev, rule = self.evidence, Rule.REPLY_LEFT_UNREAD
        why = "; ".join(sorted(ev.why_not)) or (
            f"{self.link_name} cannot show whether the client read each answer (a pty can)")
        if ev.unread_unshown and not ev.unread_checked:
            status, detail = "not checked", f"not checked on this link: {why}"
        elif ev.unread_unshown:
            status, detail = "partly checked", (
                f"checked for {ev.unread_checked} request(s), not for {ev.unread_unshown}: {why}")
        elif ev.unread_checked:
            status, detail = "checked", LINK_RULES[rule]
        else:
            status, detail = "nothing to check", "nothing to check: no request followed an answer"
        out.append({"rule": rule, "status": status, "detail": detail})
        return out

    def notes(self) -> list[str]:
        """What this run could not check, or had no occasion to (say it, do not pass it)."""
        return [f"{c['rule']}: {c['detail']}" for c in self.checks() if c["status"] != "checked"]

    def failed(self):
        return bool(self.violations)


def client_failures(checker, client) -> list[tuple[str, str]]:
    """(rule, detail) for what the client program itself did wrong: a CI job that runs its
    client here must not go green when the client died, hung or never spoke."""
    out = []
    if client.get("timed_out"):
        out.append((Rule.CLIENT_TIMEOUT, f"the client ran longer than {client['timeout']:g} s and was stopped"))
    elif client.get("exit") not in (0, None):
        out.append((Rule.CLIENT_EXIT, f"the client exited {client['exit']}"))
    if checker.frames == 0:
        out.append((Rule.NO_FRAME, "the client sent no frame"))
    return out


class TcpClientChecker(ClientChecker):
    """The same for the TCP module: every request decodes (markers, LEN, MOD, fields). The
    module takes several requests at once, so one-request-at-a-time is no rule here; the
    serial rules of use do not apply."""

    def __init__(self, grammar):
        self.board = "tcp"
        self.grammar = grammar
        self.violations = []
        self.frames = 0
        self.pending_pw = None
        self.t0 = None
        self.bufs = {}

    def checks(self):
        return [{"rule": Rule.REPLY_LEFT_UNREAD, "status": "not checked",
                 "detail": "not checked on this link: the module's end of a TCP socket cannot "
                           "see what the client has read (the kernel acknowledges bytes when "
                           "they reach the client's socket, not when the client reads them)"}]

    def observe(self, t, direction, data, peer=None, link=None):
        self.t0 = t if self.t0 is None else self.t0
        if direction == "tx":
            return
        framer = self.bufs.setdefault(peer, TcpFramer("request", max_len=1 << 20))
        for m in framer.feed(data):
            if not isinstance(m, TcpMessage):
                continue
            msg = m.raw
            self.frames += 1
            d = self.grammar.decode(msg)
            if d.errors or d.kind != "request":
                self._add(t, frame_rule(d) if d.errors else Rule.MALFORMED, msg,
                          "; ".join(d.errors) or "not a request")
