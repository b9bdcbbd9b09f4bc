"""A fuzz campaign: inputs from the generator, each judged by the oracle; findings shrunk and
written as files a person can read; a summary. Sans-I/O in the sense that matters here: the
campaign only sees targets (ModelTarget, SerialTarget, TcpTarget) and their `exchange`."""
from __future__ import annotations

import json
import random
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from tetra_conformance.spec.rules import Rule
from tetra_conformance.transport import Babbling
from tetra_conformance.transport.stall import AGAIN, STALL_MIN, doubt, judge_again
from tetra_conformance.transport.supervisor import SELF_RESET_S, Death

from .inputs import FuzzInput
from .oracle import Problem
from .shrink import shrink

PRIOR_INPUTS = 8
SATURATED = 0.8      # this share of cases failing one way: the campaign says so (and may stop)
SATURATION_MIN_CASES = 30
GONE = {Rule.NO_ANSWER, Rule.CONNECTION_CLOSED}   # after these, is the target still there?
CHURN = 1200         # connections a "connections" input opens and closes (TCP)
# after these the answer may still be coming: wait for it before the next input
# (a "no-answer" has already waited the whole window)
LINGERING = {"late-answer", "answer-in-pieces", "malformed-answer", "extra-answer"}  # inputs replayed before a finding that does not reproduce alone

# Smaller inputs tried per finding (fuzz --shrink-tries replaces them): the model's tries cost
# microseconds; on a real link each is an exchange; where the target stopped each costs a restart.
SHRINK_TRIES = {"model": 150, "link": 40, "stopped": 12}


@dataclass
class Finding:
    rule: str
    detail: str
    case: int
    input: FuzzInput
    original_length: int
    expected: list
    got: list
    key: str = ""
    written: FuzzInput | None = None  # the input as sent: with the probe that followed it
    reproduced_alone: bool = True
    shrink_tries: int = 0
    count: int = 1
    path: str | None = None
    before: list = field(default_factory=list)  # the inputs sent just before (crash findings)
    recent: list = field(default_factory=list)  # with defer_shrink: the inputs before it, to shrink later
    deferred: bool = False   # found, not yet shrunk nor confirmed (Campaign.settle does both)
    death: dict | None = None  # target-stopped: how the target went away (Death.to_json())
    why: str = ""            # why it is not confirmed (listed, not counted), when it is not

    @property
    def signature(self):
        return (self.rule, self.key)


@dataclass
class CaseDone:
    """One case as it ended: its number, input, the problems found (the first is its finding),
    what was written (with the probe) and the answer's (seconds, bytes) pieces."""
    index: int
    input: FuzzInput
    problems: list
    written: FuzzInput
    pieces: list


@dataclass
class Summary:
    cases: int = 0
    seconds: float = 0.0
    findings: list = field(default_factory=list)
    kinds: dict = field(default_factory=dict)
    end_checks: list = field(default_factory=list)
    bytes_out: int = 0
    bytes_in: int = 0
    paused: float = 0.0   # seconds the inputs asked to wait (gaps, inter-byte timeouts)
    unconfirmed: list = field(default_factory=list)  # findings no replay showed again (Finding.why)
    # inputs judged again because a stall of the host could explain what they got:
    # {"case", "rule", "host_stall_ms": [per try in doubt], "settled": judged on sound evidence}
    judged_again: list = field(default_factory=list)
    causes: dict = field(default_factory=dict)    # (rule, key) -> [cases failing so, what it means]
    withheld: dict = field(default_factory=dict)  # command -> [inputs not sent, the flag allowing it]
    stopped: str = ""     # why the campaign ended before its budget, if it did
    restarts: int = 0     # reference targets restarted after they died

    def saturation(self):
        """(share of cases, what they share) of the commonest cause of failure, or None."""
        if not self.causes or not self.cases:
            return None
        n, text = max(self.causes.values(), key=lambda v: v[0])
        return n / self.cases, text

    @property
    def exec_per_s(self):
        return self.cases / self.seconds if self.seconds else 0.0


class Campaign:
    def __init__(self, *, board, opener, oracle, generator, seed=0, cases=2000, duration=None,
                 findings_dir=None, max_findings=10, meta=None, progress=None, end_checks=(),
                 stop_on_saturation=False, defer_shrink=False, on_case=None, resume=None):
        self.board = board
        # on_case(CaseDone, summary, recent inputs, target): told as each case ends, once the
        # campaign has restarted or recovered its target (the results database listens here)
        self.on_case = on_case
        self.last_done = None
        self.resume = resume          # a fuzz.resume.ResumePoint: go on where a killed run was
        # A shard of a sharded campaign finds, and leaves shrinking to one task per cause after
        # the merge: shrinking costs most of a campaign's time, and every shard finds each cause
        self.defer_shrink = defer_shrink
        self.opener = opener          # .open() the target; .fresh() one in its start state
        self.oracle = oracle
        self.gen = generator
        self.seed = seed
        self.cases = cases
        self.duration = duration
        self.findings_dir = Path(findings_dir) if findings_dir else None
        self.max_findings = max_findings
        self.meta = meta or {}
        self.progress = progress
        self.end_checks = end_checks  # callables(target, oracle) -> list[Problem], run at the end
        self.stop_on_saturation = stop_on_saturation
        self.judged_again: list = []  # (Summary.judged_again)
        self._case_no = 0

    # --- one input ----------------------------------------------------------------------------

    def execute(self, target, inp, thorough=False):
        """-> (problems, the input as written (with its probe), expectations, answer pieces)."""
        o = self.oracle
        if inp.kind == "connections":
            return self._connections(target, inp)
        full, exps = o.with_probe(inp)
        if target.simulated:
            pieces = target.exchange(full.chunks, o.listen)
        else:
            if thorough and self.board == "tcp":
                # every answer in, then a short silence for what should not come: waiting out
                # the whole request timeout would cost each shrinking try a second
                pieces = target.exchange(full.chunks, o.listen, o.done(exps), linger=0.15)
            else:
                pieces = target.exchange(full.chunks, o.listen, None if thorough else o.done(exps))
            # judge what was sent when it was sent: a pause the scheduler stretched past the
            # inter-byte timeout makes the board drop a partial frame, rightly
            exps = o.expectations(full, target.write_times)
        write_end = target.write_times[-1] if target.write_times else 0.0
        if getattr(target, "closed", False):
            problems = o.judge(exps, pieces, write_end, closed=True) if self.board == "tcp" else \
                o.judge(exps, pieces, write_end)
        else:
            problems = o.judge(exps, pieces, write_end)
        if not problems:
            rb = o.readback(inp)
            if rb is not None:
                probe, check = rb
                p2 = target.exchange(probe.chunks, o.listen) if target.simulated else \
                    target.exchange(probe.chunks, o.listen, o.done(o.expectations(probe)))
                exps2 = o.expectations(probe)
                problems = o.judge(exps2, p2, 0.0)
                if not problems:
                    raw = b"".join(d for _, d in p2)
                    d = o.g.decode(raw, self.board, probe.base)
                    bad = check(d)
                    problems = [bad] if bad else []
                pieces = pieces + [(t + (pieces[-1][0] if pieces else 0), d) for t, d in p2]
        return problems, full, exps, pieces

    def _connections(self, target, inp):
        """A TCP input of connections, not bytes: open and close n, then a new client's probe
        must be answered within the timeout of its connect (an accept loop that sleeps, or one
        that never closes a socket, fails it)."""
        from .endchecks import new_connection
        problems, got = new_connection(target, self.oracle, int(inp.base or 0))
        full = FuzzInput(inp.kind, ((self.oracle.probe, 0.0),), inp.base)
        return problems, full, [], [(0.0, got)] if got else []

    def case(self, target, inp, thorough=False, again=AGAIN, note=False):
        """execute(), then, where nothing came back, ask whether the target is still there:
        -> (problems, written, expectations, pieces, target). A target that answers only after
        its port is reopened is one cause ("stopped answering until reopened") whatever input
        showed it; one that went away (crashed, hung, refused, rebooted: transport.supervisor)
        is a TARGET_STOPPED finding keyed by its crash site or how it went.

        Problems that a stall of this host could explain (transport/stall.py) are no verdict:
        the input is sent again on the same target, at most `again` more times (`note`: listed
        in the summary's `judged_again`); those still in doubt carry the stall
        (`Problem.stall`) and are never a finding."""
        tries = []

        def attempt():
            if tries and not target.simulated:  # the late bytes of the try before land now
                target.wait(self.oracle.listen)
                target.exchange((), 0.0)
            r = self.execute(target, inp, thorough)
            tries.append((self._in_doubt(r[0], target),) + r[1:])
            return tries[-1]
        (problems, full, exps, pieces), stalls, settled = judge_again(
            attempt, lambda r: _doubt_of(r[0]), again)
        if stalls and note:
            self.judged_again.append({"case": self._case_no, "rule": str(tries[0][0][0].rule),
                                      "host_stall_ms": [round(x * 1e3, 1) for x in stalls],
                                      "settled": settled})
        if not (any(p.rule in GONE and not p.stall for p in problems) or getattr(target, "closed", False)):
            return problems, full, exps, pieces, target
        if target.simulated:
            return self._model_gone(target, problems), full, exps, pieces, target
        death = self.opener.diagnose(target)
        if death is None:
            return problems, full, exps, pieces, target
        if death.how == "stopped-until-reopened":
            dropped = getattr(target, "closed", False)
            how = "the module closed the connection" if dropped else "the target stopped answering"
            problems = [_problem(problems[0].rule if problems else Rule.CONNECTION_CLOSED,
                                 f"{how} after this input (it answers again once "
                                 f"{'reconnected' if self.board == 'tcp' else 'its port is reopened'})",
                                 "dropped" if dropped else "hung")] + problems
        else:
            problems = [Problem(Rule.TARGET_STOPPED, f"after this input the target {death.text}",
                                death.site, death)] + problems
        return problems, full, exps, pieces, target

    def end_check(self, target, check, again=AGAIN, note=False):
        """An end check's problems, judged again while a stall of the host could explain them
        (as case() does for an input)."""
        problems, stalls, settled = judge_again(
            lambda: self._in_doubt(check(target, self.oracle), target), _doubt_of, again)
        if stalls and note:
            self.judged_again.append({"case": self._case_no, "rule": f"end check {check.__name__}",
                                      "host_stall_ms": [round(x * 1e3, 1) for x in stalls],
                                      "settled": settled})
        return problems

    def _alive(self, target) -> bool:
        """The probe is answered (late or in pieces is still an answer: a finding of its own,
        not a death); a probe whose silence a stall of the host could explain is sent again,
        and one in doubt every time counts as answered (no verdict of death on it)."""
        o = self.oracle
        probe = FuzzInput("probe", ((o.probe, 0.0),), None)

        def attempt():
            problems, *_ = self.execute(target, probe, thorough=True)
            return self._in_doubt(problems, target)
        try:
            problems, _, settled = judge_again(attempt, _doubt_of)
        except OSError:
            return False
        return not settled or (not any(p.rule in GONE for p in problems)
                               and not getattr(target, "closed", False))

    def _liveness(self, target) -> str:
        """Our model (simulated time): alive (on the same link) | hung (after reopening it) |
        dead (not even then)."""
        if self._alive(target):
            return "alive"
        target.recover()
        if self._alive(target):
            return "hung"
        target.wait(SELF_RESET_S)   # (simulated: a watchdog reset costs nothing to wait for)
        return "rebooted" if self._alive(target) else "dead"

    def _model_gone(self, target, problems):
        """Our board model in-process (simulated time): alive, hung until reopened, or dead."""
        state = self._liveness(target)
        if state == "dead":
            return [_problem(Rule.TARGET_STOPPED, "the target stopped answering after this input: "
                             "the probe gets no answer on its link and none after reopening it",
                             "stopped")] + problems
        if state == "hung":
            return [_problem(problems[0].rule if problems else Rule.CONNECTION_CLOSED,
                             "the target stopped answering after this input (it answers again "
                             "once its port is reopened)", state)] + problems
        if state == "rebooted":
            death = Death("rebooted", f"rebooted: silent, then answered again by itself within "
                          f"{SELF_RESET_S:g} s", recovered=True)
            return [Problem(Rule.TARGET_STOPPED, f"after this input the target {death.text}",
                            death.site, death)] + problems
        return problems

    def fails_with(self, rule, inp, key=None):
        """The input fails from a fresh target with the same rule and, when given, the same
        cause class (what was expected, or how the target went away), on evidence no stall of
        the host leaves in doubt (a try in doubt is made again, from a fresh target)."""
        return self.replays(lambda target: self.case(target, inp, thorough=True, again=0)[0],
                            rule, key)[0]

    def replays(self, attempt, rule, key=None):
        """Run `attempt(fresh target) -> problems` until it shows `rule` (and `key`) on sound
        evidence or runs clean, at most 1 + AGAIN times. -> (shown, why not)."""
        def once():
            try:
                target = self.opener.fresh()
            except OSError as exc:   # a device that died stays dead: that shows a crash again
                return [_problem(Rule.TARGET_STOPPED, f"a fresh target cannot be opened: {exc}", "stopped")]
            try:
                return attempt(target)
            except Babbling as exc:
                return [_problem(Rule.BABBLING, str(exc))]
            except OSError as exc:
                return [_problem(Rule.TARGET_STOPPED, f"the target went away: {exc}", "stopped")]
            finally:
                self.opener.release(target)

        def same(problems):
            return [p for p in problems if p.rule == rule and (key is None or p.key == key)]
        problems, stalls, settled = judge_again(
            once, lambda ps: min((p.stall for p in same(ps)), default=0.0))
        if not settled:
            return False, (f"every replay from a fresh target showed it only while the host "
                           f"stalled ({', '.join(f'{x * 1e3:.0f} ms' for x in stalls)} while "
                           f"waiting)")
        if any(not p.stall for p in same(problems)):
            return True, ""
        return False, "a replay from a fresh target did not show it again"

    def _in_doubt(self, problems, target):
        """Each timing problem with the stall of the host that could explain it (0.0: sound).
        Late and in pieces: the value measured against its limit; no answer: the window
        listened against the timeout."""
        if target.simulated or not problems:
            return problems
        # An input written in pieces is judged by how far apart they went out (one frame, or a
        # partial one dropped after the inter-byte timeout); a board on this host stalled long
        # enough reads them otherwise (apart, or both at once), so every verdict on it is in doubt
        inter_byte = getattr(self.oracle, "inter_byte", None)
        parted = 0.0
        if inter_byte and target.write_gaps:
            stall = target.stall.for_silence(target.local)
            if stall >= STALL_MIN and any(g < inter_byte <= g + stall or inter_byte <= g <= stall
                                          for g in target.write_gaps):
                parted = stall
        out = []
        for p in problems:
            d = parted
            if p.measured is not None:   # what stalled before the first byte, or in the gap
                stall = target.stall_to_first.total if p.rule is Rule.LATE_ANSWER else \
                    target.stall_in_gap(p.measured[0])
                d = max(d, doubt(stall, measured=p.measured))
            elif p.rule is Rule.NO_ANSWER:
                d = max(d, doubt(target.stall.for_silence(target.local),
                                 silence=(target.waited, self.oracle.timeout)))
            out.append(replace(p, stall=d) if d else p)
        return out

    # --- the loop -----------------------------------------------------------------------------

    def run(self) -> Summary:
        rnd = random.Random(self.seed)
        s = Summary()
        seen: dict[tuple, Finding] = {}
        recent: list[FuzzInput] = []
        target = self.opener.open()
        t0 = last_progress = time.monotonic()
        prev, prev_failed = None, False
        died = babbling = False
        try:
            i = 0
            if self.resume is not None:
                i, prev, prev_failed = self.resume.restore(self, rnd, s, seen, recent, target)
                t0 -= self.resume.elapsed
            while True:
                if self.duration is not None:
                    if time.monotonic() - t0 >= self.duration:
                        break
                elif i >= self.cases:
                    break
                inp = self.gen.case(rnd)
                s.kinds[inp.kind] = s.kinds.get(inp.kind, 0) + 1
                try:
                    self._case_no = i
                    problems, full, exps, pieces, target = self.case(target, inp, note=True)
                    s.paused += sum(p for _, p in full.chunks)
                    if target.leftover and prev is not None and not prev_failed:
                        self._found(s, seen, recent[:-1], prev[0], prev[1],
                                    _problem(Rule.EXTRA_ANSWER, f"{len(target.leftover)} byte(s) came after "
                                             f"the answer had ended: {target.leftover[:24].hex(' ')}"),
                                    [], [(0.0, target.leftover)], target)
                    sound = [p for p in problems if not p.stall]
                    for p in sound[:1]:  # the first problem of a case is its finding
                        self._count_cause(s, p)
                        self._found(s, seen, recent, i, inp, p, exps, pieces, target)
                        if p.rule is not Rule.TARGET_STOPPED:
                            target = self.opener.ready(target)   # shrinking may have killed it
                    if problems and not sound:
                        self._not_judged(s, i, inp, problems[0], exps, pieces)
                except Babbling as exc:  # one finding, and stop: every input would wait it out
                    self._found(s, seen, [], i, inp, _problem(Rule.BABBLING, str(exc)), [],
                                [(0.0, exc.sample)], target, shrinkable=False)
                    babbling = True
                    break
                prev, prev_failed = (i, inp), bool(problems)
                recent.append(inp)
                del recent[:-PRIOR_INPUTS]
                i += 1
                s.cases = i
                self.last_done = CaseDone(i - 1, inp, problems, full, pieces)
                if problems and problems[0].rule is Rule.TARGET_STOPPED:
                    death = problems[0].death
                    if death is not None and death.recovered:   # rebooted: back by itself
                        target = self.opener.ready(target)
                        recent.clear()
                    elif not self.opener.restartable:
                        how = death.text if death is not None else "stopped answering"
                        s.stopped = (f"the target {how} after input {i - 1}: it cannot be "
                                     f"restarted (give --target-cmd or --restart-cmd), so the "
                                     f"campaign ends here")
                        died = True
                        break
                    else:
                        target = self._restart(target, s)
                        recent.clear()
                elif problems:
                    try:
                        target = self._recover(target, problems)
                    except Babbling as exc:
                        self._found(s, seen, [], i - 1, inp, _problem(Rule.BABBLING, str(exc)), [],
                                    [(0.0, exc.sample)], target, shrinkable=False)
                        babbling = True
                        break
                if self.on_case is not None:
                    self.on_case(self.last_done, s, recent, target)
                now = time.monotonic()
                if self.progress and ((i & 63) == 0 or now - last_progress > 0.5):
                    last_progress = now
                    self.progress(s, now - t0)
                if len(seen) >= self.max_findings:
                    s.stopped = f"{len(seen)} distinct findings (--max-findings)"
                    break
                sat = s.saturation()
                if self.stop_on_saturation and sat and s.cases >= SATURATION_MIN_CASES and sat[0] >= SATURATED:
                    s.stopped = f"saturated: {sat[0]:.0%} of cases fail the same way (--stop-on-saturation)"
                    break
            for check in () if (babbling or died) else self.end_checks:
                self._case_no = s.cases
                end = FuzzInput("end-check", (), check.__name__)
                for p in self.end_check(target, check, note=True):
                    if p.stall:
                        self._not_judged(s, s.cases, end, p, [], [])
                    else:
                        self._found(s, seen, [], s.cases, end, p, [], [], target, shrinkable=False,
                                    replay=lambda t, check=check: self.end_check(t, check, again=0))
        finally:
            s.judged_again = list(self.judged_again)
            s.seconds = time.monotonic() - t0
            s.bytes_out, s.bytes_in = target.bytes_out, target.bytes_in
            gen = getattr(self.gen, "gen", self.gen)   # (a Tally wraps the generator)
            s.withheld = dict(getattr(gen, "withheld", {}) or {})
            try:
                self.opener.close(target)
            except OSError:
                pass
        if self.progress:
            self.progress(s, s.seconds)
        return s

    def _restart(self, target, s):
        """A target that died is started again (transport.supervisor), so the campaign goes on."""
        s.restarts += 1
        return self.opener.restart(target)

    def _count_cause(self, s, p):
        key = (str(p.rule), p.key)
        if key not in s.causes:
            s.causes[key] = [0, self._cause_text(p)]
        s.causes[key][0] += 1

    def _cause_text(self, p):
        o = self.oracle
        if p.rule is Rule.NO_ANSWER:
            return f"no answer within {o.listen * 1e3:.0f} ms" + (f" (expected: {p.key})" if p.key else "")
        if p.rule is Rule.LATE_ANSWER:
            return f"answers arrive later than the {o.timeout * 1e3:.0f} ms the profile allows"
        if p.rule is Rule.TARGET_STOPPED:
            return p.death.text if p.death is not None else "the target stopped answering"
        return f"{p.rule}" + (f" (expected: {p.key})" if p.key else "")

    def _recover(self, target, problems):
        rules = {p.rule for p in problems}
        if not target.simulated and rules & LINGERING:
            target.wait(self.oracle.listen)  # late bytes land now, not in the next case
            target.exchange((), 0.0)        # and are drained
        # (a target that went quiet was asked by case(): alive, or reopened and alive again)
        return target

    def _not_judged(self, s, case, inp, problem, exps, pieces):
        """An input whose every try a stall of the host could explain: no finding, listed once
        per cause as not confirmed, with the stall."""
        sig = (problem.rule, problem.key)
        for f in s.unconfirmed:
            if f.signature == sig and f.why.startswith("not judged"):
                f.count += 1
                return
        f = Finding(problem.rule, problem.detail, case, inp, len(inp), [e.describe() for e in exps],
                    [(round(t * 1e3, 3), d.hex(" ")) for t, d in pieces], key=problem.key,
                    reproduced_alone=False)
        f.why = (f"not judged: the host stalled {problem.stall * 1e3:.0f} ms while waiting, on every "
                 f"try ({1 + AGAIN})")
        s.unconfirmed.append(f)

    def _found(self, s, seen, recent, case, inp, problem, exps, pieces, target, shrinkable=True,
               replay=None):
        """A finding, once a replay from a fresh target showed it again (shrunk on the way where
        it is bytes); one no replay shows is listed as not confirmed, with why. `replay(target)
        -> problems` replays what is not an input (an end check)."""
        f = Finding(problem.rule, problem.detail, case, inp, len(inp), [e.describe() for e in exps],
                    [(round(t * 1e3, 3), d.hex(" ")) for t, d in pieces], key=problem.key)
        old = seen.get(f.signature)
        if old is not None:
            old.count += 1
            return
        seen[f.signature] = f
        if problem.rule is Rule.TARGET_STOPPED:
            f.before = [x.to_json() for x in recent]
            f.death = problem.death.to_json() if problem.death is not None else None
            back = problem.death is not None and problem.death.recovered
            # shrinking needs it started again after every try that kills it
            shrinkable = shrinkable and (self.opener.restartable or back)
        if shrinkable and inp.kind == "connections":
            shrinkable = False   # not bytes: nothing to cut
        if shrinkable and self.defer_shrink:
            f.recent, f.deferred = list(recent), True
            s.findings.append(f)
            return
        if shrinkable:
            self._shrink(f, recent)
            confirmed = f.reproduced_alone or target.simulated
        elif target.simulated:
            confirmed = True
        elif problem.rule is Rule.TARGET_STOPPED and not self.opener.restartable and \
                problem.death is not None and not problem.death.recovered:
            # a device gone for good cannot be replayed from a fresh start: the supervisor's
            # diagnosis is the replay (its probes over restart_wait, each asked again while
            # the host stalled: transport/supervisor.py), and it stays gone
            confirmed = True
        else:   # not bytes to cut (connections, an end check): replayed as is
            confirmed, f.why = self.replays(
                replay or (lambda t: self.case(t, inp, thorough=True, again=0)[0]), f.rule, f.key)
            f.reproduced_alone = confirmed
        if not confirmed:
            # On a real link, what no replay shows again may be the host's hiccup: a pty
            # delivers a byte 100+ ms late when the machine stalls, and the board rightly
            # drops a frame as timed out. Listed and written, but not counted.
            f.why = f.why or "no replay from a fresh target showed it again"
            del seen[f.signature]
            s.unconfirmed.append(f)
            if self.findings_dir:
                f.path = str(write_finding(self.findings_dir, f, self.meta | {"seed": self.seed},
                                           prefix="unconfirmed-"))
            return
        s.findings.append(f)
        if self.findings_dir:
            f.path = str(write_finding(self.findings_dir, f, self.meta | {"seed": self.seed}))

    def settle(self, f) -> bool:
        """A deferred finding shrunk and confirmed as the campaign would have at once; -> False
        if no replay shows it again on a real link (then it is listed as not confirmed)."""
        self._shrink(f, f.recent)
        f.recent, f.deferred = [], False
        confirmed = f.reproduced_alone or self.opener.kind == "model"
        f.why = "" if confirmed else (f.why or "no replay from a fresh target showed it again")
        return confirmed

    def _shrink(self, f, recent):
        rule, key = f.rule, f.key
        if not self.fails_with(rule, f.input, key):
            # it needs what came before: replay the last inputs first, then shrink them all
            seq = FuzzInput("sequence", tuple(c for x in recent + [f.input] for c in x.chunks
                                              if x.kind != "connections"), f.input.base)
            shown, why = self.replays(lambda t: self.case(t, seq, thorough=True, again=0)[0], rule, key)
            if shown:
                f.input = seq
                f.original_length = len(seq)
            else:
                f.reproduced_alone = False
                f.why = (why if "stalled" in why else
                         "no replay from a fresh target, alone or after the inputs before it, showed it again")
                return
        # a real link pays for every try; a try that kills the target pays a restart (or its
        # reset) too
        budget = self.meta.get("shrink_budget")   # (fuzz --shrink-tries)
        if budget is None:
            budget = SHRINK_TRIES["model" if self.opener.kind == "model" else
                                  "stopped" if rule is Rule.TARGET_STOPPED else "link"]
        original = f.input
        # a smaller input counts only if it fails the same way: same rule, same cause class
        f.input, f.shrink_tries = shrink(f.input, lambda x: self.fails_with(rule, x, key), budget)
        if self.opener.kind != "model" and f.input is not original:
            # On a real link a try can fail by timing (two writes read as one); keep the smaller
            # input only if it fails every time, so the finding replays
            if not all(self.fails_with(rule, f.input, key) for _ in range(3)):
                f.input = original
        # what the smallest input gets, for the finding file
        target = self.opener.fresh()
        try:
            problems, full, exps, pieces, _ = self.case(target, f.input, thorough=True)
        finally:
            self.opener.release(target)
        f.written = full
        f.expected = [e.describe() for e in exps]
        f.got = [(round(t * 1e3, 3), d.hex(" ")) for t, d in pieces]
        same = [p for p in problems if p.rule == rule]
        if same:
            f.detail = same[0].detail


def _problem(rule, detail, key=""):
    return Problem(rule, detail, key)


def _doubt_of(problems) -> float:
    """The stall that leaves every problem in doubt, or 0.0 (none, or one is sound)."""
    return min((p.stall for p in problems), default=0.0)


def _slug(inp: FuzzInput, limit=28) -> str:
    """The shrunk input, readable in a file name: its printable text, else its first bytes."""
    data = inp.data
    if inp.kind == "connections":
        return f"{inp.base}-connections"
    text = "".join(ch if ch.isalnum() or ch in "-" else "_" for ch in data.decode("latin-1")
                   if ch.isprintable() and ch.isascii())
    if data and sum(32 <= b < 127 for b in data) >= 0.8 * len(data) and text.strip("_"):
        return text.strip("_")[:limit]
    return data[:limit // 2].hex() or (inp.base or inp.kind)


def write_finding(directory: Path, f: Finding, meta: dict, prefix: str = "") -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    # named by rule and the shrunk input: the folder reads as a list of causes
    path = directory / f"{prefix}{meta.get('board', 'x')}-{f.rule}-{_slug(f.input)}-s{meta.get('seed')}-c{f.case}.json"
    data = {
        "finding": f"{f.rule}: {f.detail}",
        "rule": f.rule,
        "board": meta.get("board"), "target": meta.get("target"), "faults": meta.get("faults", []),
        "profile": meta.get("profile"), "revision": meta.get("revision"),
        "seed": meta.get("seed"), "case": f.case,
        "input_hex": f.input.data.hex(" "),
        "written_hex": (f.written or f.input).data.hex(" "),
        "input": f.input.to_json(),
        "length": len(f.input), "original_length": f.original_length,
        "shrink_tries": f.shrink_tries, "reproduced_alone": f.reproduced_alone,
        "confirmed": f.reproduced_alone or f.input.kind == "sequence",
        **({"not_confirmed_because": f.why} if f.why else {}),
        "expected": f.expected,
        "got": [{"t_ms": t, "hex": h} for t, h in f.got],
        "before": f.before,
        **({"death": f.death} if f.death else {}),
        **{k: meta[k] for k in ("target_cmd", "restart_cmd") if meta.get(k)},
        # the path as the user named the findings folder: the command works from where they ran
        "replay": replay_command(meta.get("board"), path, meta),
        "tool": meta.get("tool"),
    }
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def replay_command(board, path, meta=None) -> str:
    """The command that replays a finding as it was found: against the same --target-cmd
    (started afresh), or the same device (with its --restart-cmd); our reference and model
    targets (and their faults) are read from the file."""
    import shlex
    meta = meta or {}
    words = ["tetra-conform", "fuzz", str(board), "--replay", str(path)]
    if meta.get("target_cmd"):
        words += ["--target-cmd", meta["target_cmd"]]
    elif meta.get("target") not in (None, "reference", "model"):
        words += ["--target", str(meta["target"])]
        if meta.get("restart_cmd"):
            words += ["--restart-cmd", meta["restart_cmd"]]
    return shlex.join(words)


def read_finding(path):
    from .finding_file import load_finding
    try:
        data = load_finding(path)  # checked first: pauses, sizes, types (FindingFileError)
        return data, FuzzInput.from_json(data["input"])
    except (OSError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a finding file ({type(exc).__name__}: {exc})") from None
