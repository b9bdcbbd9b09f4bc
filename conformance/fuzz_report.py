"""The HTML page of a fuzz campaign: what was found (with its input and how to replay it),
findings against executions, and which commands met which mutation kinds (a heatmap). Reads the
campaign's Summary and a tally of the inputs tried; changes nothing in the campaign."""
from __future__ import annotations

import html
from collections import Counter
from pathlib import Path

E = html.escape


class Tally:
    """Wraps a generator and counts the inputs it made by (command, mutation kind)."""

    def __init__(self, gen):
        self.gen = gen
        self.counts: Counter = Counter()

    def case(self, rnd):
        inp = self.gen.case(rnd)
        self.counts[(inp.base or "(none)", inp.kind)] += 1
        return inp

    def __getattr__(self, name):
        return getattr(self.gen, name)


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
