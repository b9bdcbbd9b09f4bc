"""What replay shows people: one row per bad frame with all the rules it broke, a summary across
files, and the HTML page (timeline of violations per rule, response-time percentiles, per
command response times against the profile's limit). Reads ReplayReports; judges nothing."""
from __future__ import annotations

import html
from collections import Counter
from pathlib import Path

E = html.escape
TO_DEVICE = ("host_to_board", "client_to_module")
LEGEND = "> host to device (request)   < device to host (answer)"


def arrow(direction):
    return ">" if direction in TO_DEVICE else "<"


def rows(report) -> list[dict]:
    """The report's violations, one row per frame (same link, time, direction and bytes)."""
    out, index = [], {}
    for v in report.violations:
        key = (v.link, round(v.t, 9), v.direction, v.hex)
        row = index.get(key)
        if row is None:
            row = index[key] = {"t": round(v.t, 6), "link": v.link, "direction": v.direction,
                                "frame": v.hex, "rules": [], "details": [],
                                "command": v.command, "request": v.request, "around": v.around}
            out.append(row)
        if v.rule not in row["rules"]:
            row["rules"].append(v.rule)
            row["details"].append(v.detail)
    return out


def summary(reports) -> dict:
    """Across every file replayed (unreadable ones are counted, not summed)."""
    ok = [r for r in reports if not isinstance(r, dict)]
    per_rule, per_cmd = Counter(), Counter()
    for r in ok:
        per_rule.update(r.by_rule)
        per_cmd.update(r.frames)
    return {"files": len(reports), "unreadable": len(reports) - len(ok),
            "cut_short": sum(1 for r in ok if r.stopped is not None),
            "requests": sum(per_cmd.values()), "violations": sum(per_rule.values()),
            "bad_frames": sum(len(rows(r)) for r in ok),
            "violations_per_rule": dict(sorted(per_rule.items())),
            "requests_per_command": dict(sorted(per_cmd.items()))}


def _limit_ms(report, profile):
    board = report.meta.get("board", "drive")
    if board == "tcp":
        return profile.board("tcp").get("response_timeout_ms", 1000)
    return profile.board(board).get("response_timeout_ms", 100)


def _text(hexstr, tcp):
    from .frame_view import frame_text
    return frame_text(bytes.fromhex(hexstr), serial=not tcp)


def file_section(report, profile, n) -> str:
    from . import plots
    limit = _limit_ms(report, profile)
    events = {}
    for v in report.violations:
        events.setdefault(v.rule, []).append(v.t)
    lat = report.latencies or []
    per_cmd = {}
    for _, _, code, ms in lat:
        per_cmd.setdefault(code or "?", []).append(ms)
    svgs = [plots.timeline(events, report.span_s, f"file {n}: violations per rule over time"),
            plots.percentiles([(t, ms) for t, _, _, ms in lat], report.span_s, limit,
                              title=f"file {n}: response-time percentiles"),
            plots.response_times(per_cmd, limit, f"file {n}: response time per command")]
    tcp = str(report.meta.get("board")) == "tcp"
    body_rows = []
    for r in rows(report):
        around = "<br>".join(f"<span class=small>{arrow(a['direction'])} {a['t']:.4f} "
                             f"{E(a['hex'])}</span>" for a in r["around"])
        body_rows.append(
            f"<tr class=bad data-t='{r['t']:.4f}'><td>{r['t']:.4f}</td><td>{E(r['link'])}</td>"
            f"<td>{' '.join(f'<code class=rule>{E(x)}</code>' for x in r['rules'])}</td>"
            f"<td class=mono>{arrow(r['direction'])} {E(r['frame'])}<br>{E(_text(r['frame'], tcp))}</td>"
            f"<td>{E(r['command'] or '')}{'<br><span class=small>request ' + E(r['request']) + '</span>' if r['request'] else ''}</td>"
            f"<td>{'<br>'.join(E(d) for d in r['details'])}<div>{around}</div></td></tr>")
    stopped = (f"<div class=warn>Read stopped at byte {report.stopped.offset}: {E(report.stopped.reason)}"
               f"; the report covers what came before.</div>" if report.stopped is not None else "")
    per_rule = ", ".join(f"{k} {v}" for k, v in sorted(report.by_rule.items())) or "none"
    return (f"<section data-file='{E(report.path)}'><h2>{n}. {E(report.path)}</h2>"
            f"<p>{E(str(report.meta.get('board', '?')))} at revision {E(str(report.meta.get('revision', '?')))}, "
            f"{sum(report.frames.values())} requests over {report.span_s:.1f} s; violations per rule: "
            f"{E(per_rule)}</p>{stopped}{''.join(s for s in svgs if s)}"
            f"<table><tr><th>t (s)</th><th>link</th><th>rules</th><th>frame</th><th>command</th>"
            f"<th>detail (frames around: {E(LEGEND)})</th></tr>{''.join(body_rows)}</table></section>")


def write_html(path, reports, profile):
    from .report_site import CSS
    s = summary(reports)
    sections = []
    for n, r in enumerate(reports, 1):
        if isinstance(r, dict):
            sections.append(f"<section><h2>{n}. {E(r['file'])}</h2><div class=warn>"
                            f"{E(r['error'])}</div></section>")
        else:
            sections.append(file_section(r, profile, n))
    rules = ", ".join(f"{k} {v}" for k, v in s["violations_per_rule"].items()) or "none"
    page = (f"<!doctype html><html lang=en><head><meta charset=utf-8><title>tetra-conform replay"
            f"</title><style>{CSS}.mono{{font:12px ui-monospace,monospace}}code.rule{{white-space:nowrap;display:block}}</style></head><body>"
            f"<h1>Replay of {s['files']} capture{'s' if s['files'] != 1 else ''}</h1>"
            f"<div class={'cause' if s['violations'] else 'ok'}><b>{s['bad_frames']} bad frame(s), "
            f"{s['violations']} violation(s)</b> in {s['requests']} requests; per rule: {E(rules)}"
            f"{'; ' + str(s['unreadable']) + ' file(s) unreadable' if s['unreadable'] else ''}</div>"
            f"{''.join(sections)}</body></html>")
    Path(path).write_text(page, encoding="utf-8")
