"""Reports of a run: JSON (everything, with frames), JUnit XML (CI), one self-contained HTML page
(people: conformance/report_site.py), and the comparison with a baseline (regressions only)."""
from __future__ import annotations

import json
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from tetra_conformance.spec.tool_version import tool_version  # noqa: F401  (reports carry it)

from .case import FAIL, NONSTRICT, PASS, SKIPPED
from .xml_out import write_xml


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
        if r.verdict == FAIL and r.death is not None:   # the target went away during this case
            d = r.death
            ET.SubElement(tc, "failure", type=f"target-{d.how}", message=r.detail).text = \
                "\n".join(x for x in (d.text, f"crash site: {d.site}",
                                      "restarted" if d.restarted else "", _frames_text(r)) if x)
            if d.stderr_tail:
                ET.SubElement(tc, "system-err").text = d.stderr_tail
        elif r.verdict == FAIL:
            ET.SubElement(tc, "failure", message=r.detail).text = _frames_text(r)
        elif r.verdict == SKIPPED:
            ET.SubElement(tc, "skipped", message=r.detail)
        elif r.verdict == NONSTRICT:
            ET.SubElement(tc, "system-out").text = f"non-strict (SHOULD failed): {r.detail}"
    deaths = meta.get("deaths") or []
    if deaths:   # CI's summary line sees them without opening a case
        props = ET.Element("properties")
        ET.SubElement(props, "property", name="deaths", value=str(len(deaths)))
        for i, d in enumerate(deaths, 1):
            ET.SubElement(props, "property", name=f"death.{i}",
                          value=f"{d['case']}: {d['text']}" + (" (restarted)" if d["restarted"] else ""))
        suite.insert(0, props)
    root = ET.Element("testsuites")
    root.append(suite)
    write_xml(root, path)


def _frames_text(r):
    return "\n".join(f"-> {e.sent.hex(' ')}\n<- {e.received.hex(' ') or '(nothing)'}" for e in r.exchanges)


def write_html(path, results, meta):
    """The offline site of one run (conformance/report_site.py)."""
    from .report_site import write_site
    write_site(path, [to_json(results, meta)])


class BaselineError(ValueError):
    pass


def load_baseline(path) -> set:
    """Accepted failures: a previous --json report (its failed cases) or a text file of case ids."""
    p = Path(path)
    try:
        if p.stat().st_size > (16 << 20):
            raise BaselineError(f"{path}: more than 16 MiB: not a baseline")
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise BaselineError(f"{path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise BaselineError(f"{path}: byte {exc.start} is not UTF-8: not a baseline") from None
    if text.lstrip().startswith("{"):
        from .run_file import FileInputError, load_run
        try:
            data = load_run(path)
        except FileInputError as exc:
            raise BaselineError(str(exc)) from None
        return {c["id"] for c in data["cases"] if c["verdict"] == FAIL}
    return {line.split("#")[0].strip() for line in text.splitlines() if line.split("#")[0].strip()}


def compare(results, accepted: set) -> dict:
    failed = {r.case.id for r in results if r.verdict == FAIL}
    ran = {r.case.id for r in results if r.verdict != SKIPPED}
    return {"new_failures": sorted(failed - accepted),
            "fixed": sorted((accepted - failed) & ran),
            "known_failures": sorted(failed & accepted)}
