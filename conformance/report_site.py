"""The HTML report: one offline static site (no scripts, no CDN, works from file://) for one or
more runs of `check` (their --json reports).

index.html: the causes of failure first, then the matrix of case ids × runs, each cell coloured
by verdict and linked to the case's page; a pass that became a failure (against --baseline, else
against the column to its left) is marked as a regression. A page per run (its causes, response
times against the profile's limit, restore warnings) and a page per case (the cause, the step and
command it failed at, every exchange tagged setup/test/restore in hex, as text and decoded, the
failing frame highlighted beside what was expected).
"""
from __future__ import annotations

import html
import os
import re
from pathlib import Path

from tetra_conformance.spec.exchange import OK_ANSWER
from tetra_conformance.spec.framing import ETX, STX

from . import causes as causes_mod
from .frame_view import cut, decoded_fields, frame_text, split_replies

FAILED = ("fail", "non-strict")
E = html.escape

CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:1.5em 2em;color:#222}
h1{font-size:1.5em;margin:.2em 0}h2{font-size:1.15em;margin:1.4em 0 .4em}
a{color:#0b57d0}table{border-collapse:collapse}
td,th{border:1px solid #ddd;padding:3px 6px;vertical-align:top;text-align:left}
th{background:#f4f4f4;font-weight:600}
.id{white-space:nowrap;font-family:ui-monospace,monospace;font-size:12px}
td.v{text-align:center;white-space:nowrap;font-size:12px;min-width:5.5em}
td.v a{color:inherit;text-decoration:none;display:block}
.pass{background:#d7f5dd;color:#135c25}.fail{background:#f8c9c9;color:#8a1010;font-weight:600}
.nonstrict{background:#ffeab0;color:#6b4d00}.skipped{background:#eee;color:#777}.absent{background:#fff;color:#bbb}
td.regression{outline:3px solid #d00000;outline-offset:-3px;background:#ff9c9c}
.regmark{display:block;font-size:10px;font-weight:800;color:#b00000;letter-spacing:.05em}
.fixedmark{display:block;font-size:10px;color:#135c25}
.cause{border-left:5px solid #c62828;background:#fff4f4;padding:.5em .8em;margin:.4em 0}
.cause .n{font-weight:700}.ok{border-left:5px solid #2e7d32;background:#f1faf2;padding:.5em .8em}
.warn{border-left:5px solid #ef6c00;background:#fff6e8;padding:.5em .8em;margin:.4em 0}
.meta td{border:none;padding:1px 10px 1px 0}.small{font-size:12px;color:#555}
.frames td{font-family:ui-monospace,monospace;font-size:12px}
.frames td.dec{font-family:system-ui,sans-serif}
tr.failing td{background:#ffd6d6}tr.refused td{background:#fff0d9}tr.failing td.arrow{border-left:5px solid #d00000}
.step{display:inline-block;border-radius:3px;padding:0 4px;font:11px system-ui,sans-serif;color:#fff}
.step.setup{background:#6d4c41}.step.test{background:#1565c0}.step.restore{background:#6a1b9a}
.expected{background:#fffbe0}.badge{display:inline-block;border-radius:4px;padding:1px 8px}
svg.plot{max-width:100%;height:auto;display:block;margin:.5em 0}
"""


def _page(title, body, up=""):
    return (f"<!doctype html><html lang=en><head><meta charset=utf-8><title>{E(title)}</title>"
            f"<style>{CSS}</style></head><body>{up}{body}</body></html>")


def _cls(verdict):
    return (verdict or "absent").replace("-", "")


def slug(case_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", case_id)[:120] or "_"


def page_names(ids) -> dict:
    """case id -> a file name stem unique in its folder: ids that slug alike (`A B`, `A_B`), or
    differ in case only (a case-insensitive disk), get a suffix (`A_B-2`) in the order given."""
    out, taken = {}, set()
    for cid in ids:
        base = slug(cid)
        name, n = base, 1
        while name.lower() in taken:
            n += 1
            name = f"{base}-{n}"
        taken.add(name.lower())
        out[cid] = name
    return out


def counts(run) -> dict:
    """The run's verdict counts, counted here from its cases (a file's own summary is not shown)."""
    out = {"pass": 0, "fail": 0, "non-strict": 0, "skipped": 0}
    for c in run.get("cases", []):
        out[c["verdict"]] = out.get(c["verdict"], 0) + 1
    return out


def run_name(run) -> str:
    bits = [run.get("label") or str(run.get("target", "?"))]
    bits.append(f"profile {run.get('profile', '?')}")
    bits.append(f"rev {run.get('revision', '?')}")
    if run.get("faults"):
        bits.append("fault " + ", ".join(run["faults"]))
    return " · ".join(bits)


def _run_meta_rows(run):
    dur = run.get("duration_s")
    rows = [("board", run.get("board")), ("target", run.get("target")),
            ("device", run.get("label") or "—"), ("profile", run.get("profile")),
            ("revision", run.get("revision")), ("faults", ", ".join(run.get("faults") or []) or "none"),
            ("date", run.get("started") or run.get("created")),
            ("tool", f"tetra-conformance {run.get('tool_version', '?')}"),
            ("duration", f"{dur:.1f} s" if isinstance(dur, (int, float)) else "—")]
    return "".join(f"<tr><td class=small>{E(k)}</td><td>{E(str(v))}</td></tr>" for k, v in rows)


# --- comparison ---------------------------------------------------------------------------------

def verdicts(run) -> dict:
    return {c["id"]: c["verdict"] for c in run.get("cases", [])}


def compare(runs, baseline=None):
    """Per run: {case id: "regression" | "fixed"} against the baseline, else the run to its left."""
    marks = []
    for i, run in enumerate(runs):
        ref = verdicts(baseline) if baseline is not None else (verdicts(runs[i - 1]) if i else None)
        m = {}
        if ref is not None:
            for cid, v in verdicts(run).items():
                if ref.get(cid) == "pass" and v in FAILED:
                    m[cid] = "regression"
                elif ref.get(cid) in FAILED and v == "pass":
                    m[cid] = "fixed"
        marks.append(m)
    return marks


# --- pages -------------------------------------------------------------------------------------

def _causes_html(run, link=lambda cid: None, limit=12):
    groups = causes_mod.group(run)
    if not groups:
        return "<div class=ok>No case failed.</div>"
    out = []
    for g in groups:
        ids = [f"<a href='{E(link(c))}'>{E(c)}</a>" if link(c) else E(c) for c in g["cases"][:limit]]
        more = f" … and {len(g['cases']) - limit} more" if len(g["cases"]) > limit else ""
        steps = ", ".join(f"{n} in {s}" for s, n in sorted(g["steps"].items()))
        cmds = ", ".join(f"{c} {n}" for c, n in sorted(g["commands"].items(), key=lambda x: -x[1])[:8])
        out.append(f"<div class=cause data-cause='{E(g['key'])}'><span class=n>{E(g['text'])}</span>"
                   f"<div class=small>rule <code>{E(g['rule'])}</code> · failed at: {E(steps)}"
                   f"{' · commands: ' + E(cmds) if cmds else ''}</div>"
                   f"<div class=small>{' '.join(ids)}{more}</div></div>")
    return "".join(out)


def _deaths_html(run, link=lambda cid: None, tails=True, title=None):
    """The target's deaths grouped by crash site (one defect, one block): how, the report (the
    sanitizer's error, file:line, function), the cases it died in, restarted or not, and the
    end of what it wrote on stderr the first time."""
    deaths = [d for d in run.get("deaths") or [] if isinstance(d, dict)]
    if not deaths:
        return ""
    sites: dict = {}
    for d in deaths:
        sites.setdefault(str(d.get("site")), []).append(d)
    out = [f"<h2>{E(title or f'Deaths of the target ({len(deaths)}), by crash site')}</h2>"]
    for site, ds in sites.items():
        d = ds[0]
        rep = d.get("report") if isinstance(d.get("report"), dict) else None
        where = ""
        if rep:
            at = f"{rep.get('file')}:{rep.get('line')}" if rep.get("file") else "no source line"
            where = (f"<div><b>{E(str(rep.get('kind')))}</b>: {E(str(rep.get('error')))}<br>at "
                     f"<code>{E(at)}</code>" + (f" in <code>{E(str(rep.get('function')))}</code>"
                                                if rep.get("function") else "") + "</div>")
        cases = []
        for x in ds:
            cid = str(x.get("case") or "?")
            href = link(cid)
            cases.append(f"<a href='{E(href)}'>{E(cid)}</a>" if href else E(cid))
        restarted = sum(1 for x in ds if x.get("restarted"))
        back = sum(1 for x in ds if x.get("recovered"))
        after = ", ".join(t for t in (f"restarted {restarted}" if restarted else "",
                                      f"came back by itself {back}" if back else "",
                                      f"not restarted {len(ds) - restarted - back}"
                                      if len(ds) - restarted - back else "") if t)
        tail = str(d.get("stderr_tail") or "")
        n = len(ds)
        out.append(f"<div class=cause data-death='{E(str(d.get('how')))}' data-site='{E(site)}'>"
                   f"<span class=n>{n} death{'s' if n != 1 else ''}: {E(str(d.get('text')))}</span>{where}"
                   f"<div class=small>how: {E(str(d.get('how')))} · {E(after)} · in "
                   f"{' '.join(cases)}</div>"
                   + (f"<details><summary class=small>its stderr the first time ({E(cid_of(d))})"
                      f"</summary><pre>{E(tail)}</pre></details>" if tails and tail else "") + "</div>")
    return "".join(out)


def cid_of(d):
    return str(d.get("case") or "?")


def _restore_warnings(run):
    return "".join(f"<div class=warn><b>Restore warning:</b> {E(w)}</div>"
                   for w in run.get("restore_warnings") or [])


def _frame_rows(frames, board, revision, failing=None, expected=None, start=0):
    rows = []
    serial = board != "tcp"
    for i, f in enumerate(frames, start):
        sent = bytes.fromhex(f.get("sent", ""))
        got = bytes.fromhex(f.get("received", ""))
        cls = " class=failing" if i == failing else (" class=refused" if _refused(f) is not None else "")
        step = f.get("step", "test")
        pieces = f.get("pieces")
        hex_sent = sent.hex(" ")
        if pieces:
            at, parts = 0, []
            for n in pieces:
                parts.append(sent[at:at + n].hex(" "))
                at += n
            hex_sent = " | ".join(parts) + f" <span class=small>(in {len(pieces)} pieces)</span>"
        else:
            hex_sent = E(hex_sent)
        cmd = f.get("command")
        t = f.get("first_byte_ms")
        timing = "—" if t is None else f"{float(t):.1f} ms"
        if f.get("max_gap_ms"):
            timing += f", gap {float(f['max_gap_ms']):.1f} ms"
        exp = (f"<td class=expected rowspan=2><b>expected</b><br>{E(expected)}</td>"
               if i == failing and expected else ("<td rowspan=2></td>" if expected is not None else ""))
        rows.append(f"<tr{cls} data-frame={i}><td class=arrow rowspan=2>#{i + 1}<br>"
                    f"<span class='step {E(step)}'>{E(step)}</span></td>"
                    f"<td>&rarr;</td><td>{hex_sent}</td><td>{E(frame_text(sent, serial))}</td>"
                    f"<td class=dec>{E(decoded_fields(sent, board, revision, request=True)) if sent else ''}</td>"
                    f"<td rowspan=2>{E(timing)}</td>{exp}</tr>")
        if got:
            parts = split_replies(got, cmd, revision) if serial else [(got, False)]
            hexes = "<br>".join(E(p.hex(" ")) for p, _ in parts) or E(got.hex(" "))
            texts = "<br>".join(E(frame_text(p, serial)) for p, _ in parts)
            decs = "<br>".join(E("stray bytes" if stray else decoded_fields(p, board, revision, cmd))
                               for p, stray in parts)
        else:
            hexes, texts, decs = "<i>(nothing)</i>", "", ""
        rows.append(f"<tr{cls}><td>&larr;</td><td>{hexes}</td><td>{texts}</td><td class=dec>{decs}</td></tr>")
    head = ("<tr><th>#</th><th></th><th>hex</th><th>text</th><th>decoded</th><th>first byte</th>"
            + ("<th>expected</th>" if expected is not None else "") + "</tr>")
    return f"<table class=frames>{head}{''.join(rows)}</table>"


def case_page(run, case, run_href, index_href, mark=None):
    board, revision = run.get("board", "drive"), run.get("revision", "manual")
    f = case.get("failure") or {}
    verdict = case["verdict"]
    title = f"{case['id']}: {verdict}"
    up = (f"<p class=small><a href='{E(index_href)}'>matrix</a> › "
          f"<a href='{E(run_href)}'>{E(run_name(run))}</a></p>")
    body = [f"<h1><span class='badge {_cls(verdict)}'>{E(verdict)}</span> {E(case['id'])}</h1>",
            f"<p>{E(case.get('title', ''))} <span class=small>({E(case.get('section', ''))}, "
            f"{E(case.get('level', ''))})</span></p>"]
    if mark == "regression":
        body.append("<div class=cause><b>REGRESSION</b>: this case passed in the run it is compared "
                    "with.</div>")
    if verdict in FAILED:
        key = causes_mod.cause_key(case)
        group = next((g for g in causes_mod.group(run) if g["key"] == "|".join(key)), None)
        where = f"the <b>{E(f.get('step') or 'test')}</b> step"
        if f.get("command"):
            where += f", command <b>{E(f['command'])}</b>"
        frame_no = f.get("frame")
        body.append(f"<div class=cause data-cause='{E('|'.join(key))}'><span class=n>"
                    f"{E(case.get('detail', ''))}</span><div>Failed at {where}"
                    f"{f', frame #{frame_no + 1}' if frame_no is not None else ''} · rule "
                    f"<code>{E(f.get('rule') or 'case-check')}</code></div>"
                    + (f"<div class=small>Cause shared by {E(group['text'])}</div>" if group else "")
                    + "</div>")
        death = next((d for d in run.get("deaths") or [] if isinstance(d, dict)
                      and d.get("case") == case["id"]), None)
        if death:
            body.append(_deaths_html({"deaths": [death]}, title="The target went away"))
    elif verdict == "skipped":
        body.append(f"<div class=warn>Skipped: {E(case.get('detail', ''))}</div>")
    else:
        body.append(f"<div class=ok>{E(case.get('detail', ''))}</div>")
    frames = case.get("frames") or []
    for i, fr in enumerate(frames):
        flag = _refused(fr)
        if flag is not None:
            sent = bytes.fromhex(fr.get("sent", ""))
            body.append(f"<div class=warn data-refused-restore={i}><b>Restore refused:</b> exchange "
                        f"#{i + 1} {E(frame_text(sent))} was answered FLAG 0x{flag:02X}: the device "
                        f"may not be as the case found it.</div>")
    body.append(f"<h2>Exchanges ({len(frames)})</h2>")
    if frames:
        failing = f.get("frame") if verdict in FAILED else None
        body.append(_frame_rows(frames, board, revision, failing,
                                (f.get("expected") or "") if verdict in FAILED else None))
    return _page(title, "".join(body), up)


def _code_of(sent_hex):
    """The command code a request names (ZZ for an unknown one), for frames asked raw."""
    raw = bytes.fromhex(sent_hex)
    code = raw[1:3].decode("ascii", "replace") if len(raw) > 3 and raw[0] == 0x02 else ""
    return code if code.isalpha() else "other"


def _refused(frame):
    """The FLAG of a restore step's answer that is not 0x30 (a refusal), else None."""
    if frame.get("step") != "restore":
        return None
    got = bytes.fromhex(frame.get("received", ""))
    if len(got) == 4 and got[0] == STX and got[2] == ETX and OK_ANSWER < got[1] <= 0x3F:
        return got[1]
    return None


def _samples(run):
    out = {}
    for c in run.get("cases", []):
        for f in c.get("frames") or []:
            if f.get("first_byte_ms") is None:
                continue
            cmd = f.get("command") or _code_of(f.get("sent", ""))
            out.setdefault(cmd, []).append(f["first_byte_ms"])
    return out


def run_page(run, n, case_href, index_href, marks):
    from . import plots
    cases = run.get("cases", [])
    s = counts(run)
    ordered = sorted(cases, key=lambda c: (c["verdict"] not in FAILED, c["verdict"] == "pass"))
    rows = "".join(
        f"<tr><td class=id><a href='{E(case_href(c['id']))}'>{E(c['id'])}</a></td>"
        f"<td class='v {_cls(c['verdict'])}{' regression' if marks.get(c['id']) == 'regression' else ''}'>"
        f"{E(c['verdict'])}</td><td>{E(c.get('title', ''))}<div class=small>{E(cut(c.get('detail', ''), 200))}"
        f"</div></td></tr>" for c in ordered)
    limit = (run.get("limits") or {}).get("response_timeout_ms")
    svg = plots.response_times(_samples(run), limit, f"run {n}: first byte per command")
    body = (f"<h1>Run {n}: {E(run_name(run))}</h1><table class=meta>{_run_meta_rows(run)}</table>"
            f"<p><b>{s.get('pass', 0)}</b> passed, <b>{s.get('fail', 0)}</b> failed, "
            f"<b>{s.get('non-strict', 0)}</b> non-strict, <b>{s.get('skipped', 0)}</b> skipped</p>"
            f"{_restore_warnings(run)}<h2>Causes of failure</h2>{_causes_html(run, case_href)}"
            f"{_deaths_html(run, case_href)}"
            f"<h2>Response times against the profile's limit</h2>{svg or '<p>no timed answers</p>'}"
            f"<h2>Cases (failures first)</h2><table><tr><th>id</th><th>verdict</th><th>case</th></tr>{rows}</table>")
    if run.get("restore_frames"):
        body += (f"<h2>Restore at the end of the run</h2>"
                 f"{_frame_rows(run['restore_frames'], run.get('board', 'drive'), run.get('revision', 'manual'))}")
    return _page(f"run {n}: {run_name(run)}", body, f"<p class=small><a href='{E(index_href)}'>matrix</a></p>")


def index_page(runs, marks, run_href, case_href, baseline=None):
    ids, seen = [], set()
    for run in runs:
        for c in run.get("cases", []):
            if c["id"] not in seen:
                seen.add(c["id"])
                ids.append(c["id"])
    vs = [verdicts(r) for r in runs]
    order = {cid: i for i, cid in enumerate(ids)}
    ids.sort(key=lambda cid: (not any(m.get(cid) == "regression" for m in marks),
                              not any(v.get(cid) in FAILED for v in vs), order[cid]))
    against = "the baseline" if baseline is not None else "the column to its left"
    head = "".join(
        f"<th><a href='{E(run_href(i))}'>run {i + 1}</a><div class=small>{E(run_name(r))}</div>"
        f"<div class=small>{E(str(r.get('started') or r.get('created', '')))} · "
        f"{E(str(r.get('duration_s', '?')))} s · v{E(str(r.get('tool_version', '?')))}</div></th>"
        for i, r in enumerate(runs))
    rows = []
    for cid in ids:
        cells = []
        for i, v in enumerate(vs):
            verdict = v.get(cid)
            mark = marks[i].get(cid)
            if verdict is None:
                cells.append("<td class='v absent'>—</td>")
                continue
            extra = {"regression": "<span class=regmark>▼ REGRESSION</span>",
                     "fixed": "<span class=fixedmark>▲ fixed</span>"}.get(mark, "")
            cells.append(f"<td class='v {_cls(verdict)}{' regression' if mark == 'regression' else ''}' "
                         f"data-case='{E(cid)}' data-run={i + 1} data-verdict='{E(verdict)}'>"
                         f"<a href='{E(case_href(i, cid))}'>{E(verdict)}{extra}</a></td>")
        rows.append(f"<tr><td class=id>{E(cid)}</td>{''.join(cells)}</tr>")
    regs = [sum(1 for x in m.values() if x == "regression") for m in marks]
    summary = "".join(
        f"<li><a href='{E(run_href(i))}'>run {i + 1}</a> ({E(run_name(r))}): "
        f"{counts(r)['fail']} failed"
        f"{f', <b class=regmark style=display:inline>{regs[i]} regressions</b>' if regs[i] else ''}</li>"
        for i, r in enumerate(runs))
    cause_blocks = "".join(
        f"<h3>run {i + 1}: {E(run_name(r))}</h3>{_restore_warnings(r)}"
        f"{_causes_html(r, lambda cid, i=i: case_href(i, cid), 6)}"
        f"{_deaths_html(r, lambda cid, i=i: case_href(i, cid), tails=False)}"
        for i, r in enumerate(runs) if any(c['verdict'] in FAILED for c in r.get('cases', []))
        or r.get("restore_warnings"))
    body = (f"<h1>Conformance: {len(runs)} run{'s' if len(runs) != 1 else ''} of "
            f"{E(', '.join(sorted({str(r.get('board')) for r in runs})))}</h1><ul>{summary}</ul>"
            f"<h2>Causes of failure</h2>{cause_blocks or '<div class=ok>No case failed.</div>'}"
            f"<h2>Matrix</h2><p class=small>Regressions (a pass that became a failure) are marked "
            f"against {against}. Each cell opens the case.</p>"
            f"<table class=matrix><tr><th>case</th>{head}</tr>{''.join(rows)}</table>")
    return _page("tetra-conformance report", body)


def write_site(path, runs, baseline=None) -> dict:
    """Write the site. `path` is a folder (index.html inside) or NAME.html (its other pages go
    in NAME_files/ beside it). Returns what the matrix shows, for --json."""
    path = Path(path)
    if path.suffix.lower() in (".html", ".htm"):
        index, pages = path, path.parent / f"{path.stem}_files"
    else:
        index, pages = path / "index.html", path
    pages.mkdir(parents=True, exist_ok=True)
    marks = compare(runs, baseline)

    def rel(target, frm):
        return os.path.relpath(target, frm.parent).replace(os.sep, "/")

    run_file = lambda i: pages / f"run{i + 1}.html"  # noqa: E731
    names = [page_names(c["id"] for c in run.get("cases", [])) for run in runs]
    case_file = lambda i, cid: pages / "cases" / f"run{i + 1}" / f"{names[i][cid]}.html"  # noqa: E731
    for i, run in enumerate(runs):
        rp = run_file(i)
        (pages / "cases" / f"run{i + 1}").mkdir(parents=True, exist_ok=True)
        rp.write_text(run_page(run, i + 1, lambda cid, i=i, rp=rp: rel(case_file(i, cid), rp),
                               rel(index, rp), marks[i]), encoding="utf-8")
        for c in run.get("cases", []):
            cp = case_file(i, c["id"])
            cp.write_text(case_page(run, c, rel(rp, cp), rel(index, cp), marks[i].get(c["id"])),
                          encoding="utf-8")
    index.write_text(index_page(runs, marks, lambda i: rel(run_file(i), index),
                                lambda i, cid: rel(case_file(i, cid), index), baseline),
                     encoding="utf-8")
    return {"index": str(index),
            "runs": [{"name": run_name(r), "board": r.get("board"), "target": r.get("target"),
                      "profile": r.get("profile"), "revision": r.get("revision"),
                      "label": r.get("label"), "started": r.get("started") or r.get("created"),
                      "tool_version": r.get("tool_version"), "duration_s": r.get("duration_s"),
                      "summary": counts(r),
                      "causes": [{k: g[k] for k in ("rule", "text", "count", "cases", "steps")}
                                 for g in causes_mod.group(r)],
                      "regressions": sorted(c for c, m in marks[i].items() if m == "regression"),
                      "fixed": sorted(c for c, m in marks[i].items() if m == "fixed"),
                      "restore_warnings": r.get("restore_warnings") or []}
                     for i, r in enumerate(runs)]}
