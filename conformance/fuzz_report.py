"""The HTML page of a fuzz campaign: what was found (with its input and how to replay it),
findings against executions, and which commands met which mutation kinds (a heatmap). Reads the
campaign's Summary and a tally of the inputs tried; changes nothing in the campaign."""
from __future__ import annotations

import html
from collections import Counter
from pathlib import Path

E = html.escape


class Tally:
    """Wraps a generator and counts the inputs it made by (command, mutation kind); with a
    Coverage, also feeds it every request frame the inputs hold."""

    def __init__(self, gen, coverage=None):
        self.gen = gen
        self.counts: Counter = Counter()
        self.coverage = coverage
        self.last = None

    def case(self, rnd):
        inp = self.gen.case(rnd)
        self.counts[(inp.base or "(none)", inp.kind)] += 1
        self.last = inp
        if self.coverage is not None:
            self._requests(inp.data)
        return inp

    def _requests(self, data):
        cov = self.coverage
        if cov.tcp:
            from tetra_conformance.spec.tcp_module import END_MARKER
            for msg in data.split(END_MARKER)[:-1]:
                cov.request(msg + END_MARKER)
            return
        from tetra_conformance.spec import FramingError, StreamDecoder
        for e in StreamDecoder("request").feed(data):
            if isinstance(e, FramingError):
                cov.malformed += 1
            else:
                cov.request(e.raw)

    def __getattr__(self, name):
        return getattr(self.gen, name)


class AnswerTally:
    """Wraps the oracle: the first answer to each input goes to the coverage, as the answer to
    the command the input was made from."""

    def __init__(self, oracle, tally):
        self.oracle = oracle
        self.tally = tally

    def judge(self, exps, pieces, write_end, **kw):
        inp, cov = self.tally.last, self.tally.coverage
        if inp is not None and inp.base:
            stream = b"".join(d for _, d in pieces)
            if cov.tcp:
                from tetra_conformance.spec.tcp_module import END_MARKER
                first = stream.split(END_MARKER)[0] + END_MARKER if END_MARKER in stream else (stream or None)
            else:
                from .frame_view import split_replies
                frames = [f for f, stray in split_replies(stream, inp.base, cov.revision) if not stray]
                first = frames[0] if frames else None
            cov.answer(first, inp.base)
            self.tally.last = None  # the read-back of the same input is not its answer
        return self.oracle.judge(exps, pieces, write_end, **kw)

    def __getattr__(self, name):
        return getattr(self.oracle, name)


def write_html(path, summary, meta, tried: Counter, seed):
    from . import plots
    from .frame_view import cut
    from .report_site import CSS
    found = sorted(summary.findings, key=lambda f: f.case)
    points = [(0, 0)] + [(f.case + 1, i + 1) for i, f in enumerate(found)] + [(summary.cases, len(found))]
    svgs = [plots.findings_curve(points, "findings against executions"),
            plots.heatmap(dict(tried), "commands × mutation kinds tried")]
    rows = "".join(
        f"<tr><td><code>{E(f.rule)}</code></td><td>{E(f.detail)}</td><td>{f.count}</td><td>{f.case}</td>"
        f"<td class=mono>{E(cut(f.input.data.hex(' '), 120))}</td>"
        f"<td>{E(f.path or '')}</td></tr>" for f in found)
    title = f"fuzz {meta.get('board')} @ {meta.get('target')}"
    faults = ", ".join(meta.get("faults") or []) or "none"
    body = (f"<h1>Fuzz campaign: {E(str(meta.get('board')))} board</h1>"
            f"<p>target {E(str(meta.get('target')))}, profile {E(str(meta.get('profile')))}, revision "
            f"{E(str(meta.get('revision')))}, faults {E(faults)}, seed {seed}: {summary.cases} inputs in "
            f"{summary.seconds:.1f} s ({summary.exec_per_s:,.0f} exec/s)</p>"
            + (f"<div class=cause><b>{len(found)} finding(s)</b></div>" if found else
               "<div class=ok>Nothing found.</div>")
            + (f"<table><tr><th>rule</th><th>detail</th><th>seen</th><th>case</th><th>input</th>"
               f"<th>file</th></tr>{rows}</table>" if found else "")
            + "".join(s for s in svgs if s))
    page = (f"<!doctype html><html lang=en><head><meta charset=utf-8><title>{E(title)}</title>"
            f"<style>{CSS}.mono{{font:12px ui-monospace,monospace}}</style></head><body>{body}</body></html>")
    Path(path).write_text(page, encoding="utf-8")
