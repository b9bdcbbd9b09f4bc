"""A fuzz campaign: inputs from the generator, each judged by the oracle; findings shrunk and
written as files a person can read; a summary. Sans-I/O in the sense that matters here: the
campaign only sees targets (ModelTarget, SerialTarget, TcpTarget) and their `exchange`."""
from __future__ import annotations

import json
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

from tetra_conformance.spec.rules import Rule
from tetra_conformance.transport import Babbling

from .inputs import FuzzInput
from .oracle import Problem
from .shrink import shrink

PRIOR_INPUTS = 8
# after these the answer may still be coming: wait for it before the next input
# (a "no-answer" has already waited the whole window)
LINGERING = {"late-answer", "answer-in-pieces", "malformed-answer", "extra-answer"}  # inputs replayed before a finding that does not reproduce alone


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

    @property
    def signature(self):
        return (self.rule, self.key)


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
    unconfirmed: list = field(default_factory=list)  # timing anomalies that did not happen again

    @property
    def exec_per_s(self):
        return self.cases / self.seconds if self.seconds else 0.0


class Campaign:
    def __init__(self, *, board, opener, oracle, generator, seed=0, cases=2000, duration=None,
                 findings_dir=None, max_findings=10, meta=None, progress=None, end_checks=()):
        self.board = board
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

    # --- one input ----------------------------------------------------------------------------

    def execute(self, target, inp, thorough=False):
        """-> (problems, the input as written (with its probe), expectations, answer pieces)."""
        o = self.oracle
        full, exps = o.with_probe(inp)
        if target.simulated:
            pieces = target.exchange(full.chunks, o.listen)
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

    def fails_with(self, rule, inp):
        target = self.opener.fresh()
        try:
            problems, *_ = self.execute(target, inp, thorough=True)
            return any(p.rule == rule for p in problems)
        finally:
            self.opener.release(target)

    # --- the loop -----------------------------------------------------------------------------

    def run(self) -> Summary:
        rnd = random.Random(self.seed)
        s = Summary()
        seen: dict[tuple, Finding] = {}
        recent: list[FuzzInput] = []
        target = self.opener.open()
        t0 = time.monotonic()
        prev, prev_failed = None, False
        babbling = False
        try:
            i = 0
            while True:
                if self.duration is not None:
                    if time.monotonic() - t0 >= self.duration:
                        break
                elif i >= self.cases:
                    break
                inp = self.gen.case(rnd)
                s.kinds[inp.kind] = s.kinds.get(inp.kind, 0) + 1
                try:
                    problems, full, exps, pieces = self.execute(target, inp)
                    s.paused += sum(p for _, p in full.chunks)
                    if target.leftover and prev is not None and not prev_failed:
                        self._found(s, seen, recent[:-1], prev[0], prev[1],
                                    _problem("extra-answer", f"{len(target.leftover)} byte(s) came after "
                                             f"the answer had ended: {target.leftover[:24].hex(' ')}"),
                                    [], [(0.0, target.leftover)], target)
                    for p in problems[:1]:  # the first problem of a case is its finding
                        self._found(s, seen, recent, i, inp, p, exps, pieces, target)
                    if problems:
                        target = self._recover(target, problems)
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
                if self.progress and (i & 63) == 0:
                    self.progress(s, time.monotonic() - t0)
                if len(seen) >= self.max_findings:
                    break
            for check in () if babbling else self.end_checks:
                for p in check(target, self.oracle):
                    self._found(s, seen, [], s.cases, FuzzInput("end-check", (), check.__name__),
                                p, [], [], target, shrinkable=False)
        finally:
            s.seconds = time.monotonic() - t0
            s.bytes_out, s.bytes_in = target.bytes_out, target.bytes_in
            self.opener.close(target)
        if self.progress:
            self.progress(s, s.seconds)
        return s

    def _recover(self, target, problems):
        rules = {p.rule for p in problems}
        if not target.simulated and rules & LINGERING:
            target.wait(self.oracle.listen)  # late bytes land now, not in the next case
            target.exchange((), 0.0)        # and are drained
        if rules & {"no-answer", "connection-closed"}:
            target.recover()  # what a host does with a board that went quiet: reopen the port
        return target

    def _found(self, s, seen, recent, case, inp, problem, exps, pieces, target, shrinkable=True):
        f = Finding(problem.rule, problem.detail, case, inp, len(inp), [e.describe() for e in exps],
                    [(round(t * 1e3, 3), d.hex(" ")) for t, d in pieces], key=problem.key)
        old = seen.get(f.signature)
        if old is not None:
            old.count += 1
            return
        seen[f.signature] = f
        if shrinkable:
            self._shrink(f, recent)
            if not f.reproduced_alone and not target.simulated:
                # On a real link, what no replay shows again may be the host's hiccup: a pty
                # delivers a byte 100+ ms late when the machine stalls, and the board rightly
                # drops a frame as timed out. Listed and written, but not counted.
                del seen[f.signature]
                s.unconfirmed.append(f)
                if self.findings_dir:
                    f.path = str(write_finding(self.findings_dir, f, self.meta | {"seed": self.seed}))
                return
        s.findings.append(f)
        if self.findings_dir:
            f.path = str(write_finding(self.findings_dir, f, self.meta | {"seed": self.seed}))

    def _shrink(self, f, recent):
        rule = f.rule
        if not self.fails_with(rule, f.input):
            # it needs what came before: replay the last inputs first, then shrink them all
            seq = FuzzInput("sequence", tuple(c for x in recent + [f.input] for c in x.chunks), f.input.base)
            if self.fails_with(rule, seq):
                f.input = seq
                f.original_length = len(seq)
            else:
                f.reproduced_alone = False
                return
        budget = 150 if self.opener.kind == "model" else 40  # a real link pays for every try
        original = f.input
        f.input, f.shrink_tries = shrink(f.input, lambda x: self.fails_with(rule, x), budget)
        if self.opener.kind != "model" and f.input is not original:
            # On a real link a try can fail by timing (two writes read as one); keep the smaller
            # input only if it fails every time, so the finding replays
            if not all(self.fails_with(rule, f.input) for _ in range(3)):
                f.input = original
        # what the smallest input gets, for the finding file
        target = self.opener.fresh()
        try:
            problems, full, exps, pieces = self.execute(target, f.input, thorough=True)
        finally:
            self.opener.release(target)
        f.written = full
        f.expected = [e.describe() for e in exps]
        f.got = [(round(t * 1e3, 3), d.hex(" ")) for t, d in pieces]
        same = [p for p in problems if p.rule == rule]
        if same:
            f.detail = same[0].detail


def _problem(rule, detail):
    return Problem(rule, detail)


def write_finding(directory: Path, f: Finding, meta: dict) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    base = (f.input.base or f.input.kind).replace("/", "_")
    path = directory / f"{meta.get('board', 'x')}-{f.rule}-{base}-s{meta.get('seed')}-c{f.case}.json"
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
        "expected": f.expected,
        "got": [{"t_ms": t, "hex": h} for t, h in f.got],
        "replay": f"tetra-conform fuzz {meta.get('board')} --replay {path.name}",
        "tool": meta.get("tool"),
    }
    path.write_text(json.dumps(data, indent=1) + "\n")
    return path


def read_finding(path):
    from .finding_file import load_finding
    try:
        data = load_finding(path)  # checked first: pauses, sizes, types (FindingFileError)
        return data, FuzzInput.from_json(data["input"])
    except (OSError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a finding file ({type(exc).__name__}: {exc})") from None
