"""Reports of a run: JSON (everything, with frames), JUnit XML (CI), one self-contained HTML page
(people), and the comparison with a baseline (regressions only)."""
from __future__ import annotations

import html
import json
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from .case import FAIL, NONSTRICT, PASS, SKIPPED


def summary(results):
    out = {PASS: 0, FAIL: 0, NONSTRICT: 0, SKIPPED: 0}
    for r in results:
        out[r.verdict] += 1
    return out


def to_json(results, meta) -> dict:
    return {"tool": "tetra-conformance", "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **meta, "summary": summary(results), "cases": [r.to_json() for r in results]}


def write_json(path, results, meta):
    Path(path).write_text(json.dumps(to_json(results, meta), indent=1))


def write_junit(path, results, meta):
    s = summary(results)
    suite = ET.Element("testsuite", name=f"tetra-conformance {meta['board']}", tests=str(len(results)),
                       failures=str(s[FAIL]), skipped=str(s[SKIPPED]),
                       time=f"{sum(r.seconds for r in results):.3f}")
    for r in results:
        tc = ET.SubElement(suite, "testcase", classname=f"{meta['board']}.{r.case.section}",
                           name=f"{r.case.id} {r.case.title}", time=f"{r.seconds:.4f}")
        if r.verdict == FAIL:
            ET.SubElement(tc, "failure", message=r.detail).text = _frames_text(r)
        elif r.verdict == SKIPPED:
            ET.SubElement(tc, "skipped", message=r.detail)
        elif r.verdict == NONSTRICT:
            ET.SubElement(tc, "system-out").text = f"non-strict (SHOULD failed): {r.detail}"
    root = ET.Element("testsuites")
    root.append(suite)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


def _frames_text(r):
    return "\n".join(f"-> {e.sent.hex(' ')}\n<- {e.received.hex(' ') or '(nothing)'}" for e in r.exchanges)


def write_html(path, results, meta):
    s = summary(results)
    rows = []
    for r in results:
        frames = "".join(
            f"<div class=fr><span class=tx>&rarr; {html.escape(e.sent.hex(' '))}</span><br>"
            f"<span class=rx>&larr; {html.escape(e.received.hex(' ') or '(nothing)')}</span>"
            f"<span class=t> {'' if e.first_byte is None else f'{e.first_byte * 1e3:.2f} ms'}</span></div>"
            for e in r.exchanges)
        rows.append(f"<tr class={r.verdict.replace('-', '')}><td>{html.escape(r.case.id)}</td>"
                    f"<td>{html.escape(r.case.title)}</td><td>{html.escape(r.case.section)}</td>"
                    f"<td>{r.case.level}</td><td><b>{r.verdict}</b></td>"
                    f"<td>{html.escape(r.detail)}<details><summary>frames ({len(r.exchanges)})</summary>"
                    f"{frames}</details></td></tr>")
    page = f"""<!doctype html><html><head><meta charset=utf-8>
<title>tetra-conformance: {html.escape(meta['board'])} @ {html.escape(str(meta['target']))}</title>
<style>body{{font:14px system-ui,sans-serif;margin:2em}}table{{border-collapse:collapse;width:100%}}
td,th{{border-bottom:1px solid #ddd;padding:4px 8px;vertical-align:top;text-align:left}}
tr.fail td{{background:#fde8e8}}tr.nonstrict td{{background:#fff6dd}}tr.skipped td{{color:#888}}
.fr{{font:12px monospace;margin:4px 0}}.rx{{color:#036}}.t{{color:#888}}</style></head><body>
<h1>Conformance: {html.escape(meta['board'])} board</h1>
<p>Target <code>{html.escape(str(meta['target']))}</code>, revision {html.escape(meta['revision'])},
profile {html.escape(meta['profile'])}{', faults ' + html.escape(', '.join(meta['faults'])) if meta['faults'] else ''}.</p>
<p><b>{s[PASS]}</b> passed, <b>{s[FAIL]}</b> failed, <b>{s[NONSTRICT]}</b> non-strict,
<b>{s[SKIPPED]}</b> skipped.</p>
<table><tr><th>id</th><th>case</th><th>section</th><th>level</th><th>verdict</th><th>detail</th></tr>
{''.join(rows)}</table></body></html>"""
    Path(path).write_text(page, encoding="utf-8")


class BaselineError(ValueError):
    pass


def load_baseline(path) -> set:
    """Accepted failures: a previous --json report (its failed cases) or a text file of case ids."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise BaselineError(f"{path}: {exc.strerror}") from None
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
            return {c["id"] for c in data["cases"] if c["verdict"] == FAIL}
        except (ValueError, KeyError, TypeError) as exc:
            raise BaselineError(f"{path}: not a tetra-conform --json report ({exc})") from None
    return {line.split("#")[0].strip() for line in text.splitlines() if line.split("#")[0].strip()}


def compare(results, accepted: set) -> dict:
    failed = {r.case.id for r in results if r.verdict == FAIL}
    ran = {r.case.id for r in results if r.verdict != SKIPPED}
    return {"new_failures": sorted(failed - accepted),
            "fixed": sorted((accepted - failed) & ran),
            "known_failures": sorted(failed & accepted)}
