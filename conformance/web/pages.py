"""The pages of `--web` and `tetra-conform web`, read from the results database. Everything
from the database is escaped (it may hold a hostile device's bytes); the pages load nothing
from the network, and read with scripts off (they reload themselves while a run goes on)."""
from __future__ import annotations

import html

from tetra_conformance.conformance import causes as causes_mod
from tetra_conformance.conformance.report_site import CSS as REPORT_CSS
from tetra_conformance.conformance.report_site import case_page
from tetra_conformance.conformance.resultsdb import read
from tetra_conformance.conformance.resultsdb.check_runs import export as check_export

from .plot import response_plot

E = html.escape
RELOAD_S = 3
POLL_MS = 1000

CSS = REPORT_CSS + """
progress{width:24em;height:1.1em;vertical-align:middle}
.big{font-size:1.35em;font-weight:700}.status{display:inline-block;border-radius:4px;padding:1px 8px}
.status.running{background:#e3f2fd;color:#0d47a1}.status.done{background:#d7f5dd;color:#135c25}
.status.interrupted{background:#ffeab0;color:#6b4d00}.status.error{background:#f8c9c9;color:#8a1010}
code.hex{font-size:12px;word-break:break-all}
"""

LIVE_JS = """(function () {
  var el = document.getElementById('live');
  if (!el) { return; }
  var src = el.getAttribute('data-src'), updates = 0;
  function tick() {
    if (el.getAttribute('data-running') !== '1') { return; }
    fetch(src, {cache: 'no-store'}).then(function (r) {
      if (!r.ok) { throw new Error('HTTP ' + r.status); }
      return r.json();
    }).then(function (d) {
      el.innerHTML = d.html;            /* escaped by the server */
      el.setAttribute('data-running', d.running ? '1' : '0');
      updates += 1;
      el.setAttribute('data-updates', String(updates));
    }).catch(function () {}).then(function () { setTimeout(tick, %d); });
  }
  setTimeout(tick, %d);
})();
""" % (POLL_MS, POLL_MS)


def _page(title, body, running=False):
    reload = f"<noscript><meta http-equiv=refresh content={RELOAD_S}></noscript>" if running else ""
    note = (f"<noscript><p class=small>Scripts are off: this page reloads itself every {RELOAD_S} s "
            f"while the run goes on.</p></noscript>") if running else ""
    return (f"<!doctype html><html lang=en><head><meta charset=utf-8><title>{E(title)}</title>"
            f"<link rel=stylesheet href=/static/site.css>{reload}</head><body>{note}{body}"
            f"<script src=/static/live.js defer></script></body></html>")


def _num(v, fmt="{:,}"):
    return fmt.format(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else "—"


def run_title(run) -> str:
    bits = [f"run {run['id']}", str(run.get("kind")), str(run.get("board") or "")]
    if run.get("target"):
        bits.append(str(run["target"]))
    if run.get("faults"):
        bits.append("fault " + ", ".join(map(str, run["faults"])))
    return " · ".join(b for b in bits if b)


def _status(run):
    st = str(run.get("status"))
    code = run.get("exit_code")
    return (f"<span class='status {E(st)}' data-status='{E(st)}'>{E(st)}"
            f"{f' (exit {code})' if isinstance(code, int) else ''}</span>")


# --- the index ------------------------------------------------------------------------------------

def index_page(db):
    runs = read.list_runs(db, last=200)
    running = any(r["status"] == "running" for r in runs)
    body = (f"<h1>Runs in {E(db.path)}</h1><section id=live data-src=/live "
            f"data-running={int(running)}>{index_live(db, runs)}</section>")
    return _page("tetra-conform runs", body, running)


def index_live(db, runs=None):
    runs = runs if runs is not None else read.list_runs(db, last=200)
    if not runs:
        return "<p>No run recorded yet.</p>"
    rows = "".join(
        f"<tr><td><a href='/runs/{r['id']}'>{r['id']}</a></td><td>{E(str(r.get('kind')))}</td>"
        f"<td>{E(str(r.get('board') or ''))}</td><td>{E(str(r.get('target') or ''))}</td>"
        f"<td>{E(', '.join(map(str, r.get('faults') or [])) or '—')}</td><td>{_status(r)}</td>"
        f"<td>{E(str(r.get('started') or ''))}</td>"
        f"<td>{_num(r.get('done'))} / {_num(r.get('total'))}</td><td>{E(read.summary_text(r))}</td></tr>"
        for r in reversed(runs))
    return ("<table><tr><th>run</th><th>kind</th><th>board</th><th>target</th><th>faults</th>"
            f"<th>status</th><th>started</th><th>cases</th><th>summary</th></tr>{rows}</table>")


# --- one run ----------------------------------------------------------------------------------

def run_page(db, run_id):
    run = read.get_run(db, run_id)
    running = run["status"] == "running"
    meta = [("kind", run.get("kind")), ("board", run.get("board")), ("target", run.get("target")),
            ("device", run.get("label") or "—"), ("profile", run.get("profile")),
            ("revision", run.get("revision")),
            ("faults", ", ".join(map(str, run.get("faults") or [])) or "none"),
            ("seed", run.get("seed")), ("started", run.get("started")),
            ("tool", f"tetra-conformance {run.get('tool_version') or '?'}"),
            ("command", run.get("command"))]
    rows = "".join(f"<tr><td class=small>{E(k)}</td><td>{E(str(v))}</td></tr>" for k, v in meta
                   if v is not None)
    body = (f"<p class=small><a href='/'>all runs</a></p><h1>{E(run_title(run))}</h1>"
            f"<table class=meta>{rows}</table>"
            f"<section id=live data-src='/runs/{run['id']}/live' data-running={int(running)}>"
            f"{run_live(db, run)}</section>")
    return _page(run_title(run), body, running)


def run_live(db, run) -> str:
    """The part of a run's page that changes while it runs."""
    rid = run["id"]
    done, total = run.get("done") or 0, run.get("total")
    elapsed = run.get("elapsed_s") or 0.0
    rate = done / elapsed if elapsed > 0 else 0.0
    eta = (total - done) / rate if rate and isinstance(total, int) and total >= done else None
    pct = f"<progress max='{total}' value='{done}'></progress>" if isinstance(total, int) and total else ""
    out = [f"<p class=big><span id=progress data-done={int(done)} data-total={int(total or 0)}>"
           f"{done:,} / {_num(total)} cases</span> {pct}</p>",
           f"<p>{_status(run)} · <span id=rate>{rate:,.1f} cases/s</span> · "
           f"<span id=eta>ETA {_duration(eta) if run['status'] == 'running' else '—'}</span> · "
           f"{_duration(elapsed)} run"
           + (f" · resumed {run['resumed']}×" if run.get("resumed") else "") + "</p>"]
    if run.get("current") and run["status"] == "running":
        out.append(f"<p>current case: <code id=current>{E(str(run['current']))}</code></p>")
    if run.get("error") and run["status"] != "done":
        out.append(f"<div class=warn>{E(str(run['error']))}</div>")
    out.append("<h2>Causes of failure so far</h2>" + _causes(db, run))
    found = read.findings(db, rid, limit=50)
    out.append(f"<h2>Findings ({len(found)})</h2>" + _findings(found))
    limit = ((run.get("extra") or {}).get("limits") or {}).get("response_timeout_ms")
    out.append("<h2>Response times</h2>" + response_plot(read.response_times(db, rid), total or done,
                                                      limit if isinstance(limit, (int, float)) else None))
    if run.get("kind") == "check":
        out.append(_check_cases(db, rid))
    return "".join(out)


def _duration(s):
    if s is None:
        return "—"
    s = float(s)
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h"


def _causes(db, run) -> str:
    if run.get("kind") == "check":
        groups = [(g["text"], g["count"]) for g in causes_mod.group(check_export(db, run["id"]))]
    elif run.get("kind") == "fuzz" and isinstance((run.get("progress") or {}).get("causes"), list):
        groups = [(str(c[0]), c[1]) for c in run["progress"]["causes"]
                  if isinstance(c, list) and len(c) == 2]
    else:
        groups = [(f"{n} case(s): {c}", n) for c, n in read.causes_so_far(db, run["id"])]
    if not groups:
        return "<div class=ok id=causes>No failure so far.</div>"
    return "<div id=causes>" + "".join(
        f"<div class=cause><span class=n>{E(str(text))}</span>"
        + (f" <span class=small>({_num(n)} case(s))</span>" if run.get("kind") == "fuzz" else "")
        + "</div>" for text, n in groups) + "</div>"


def _findings(found) -> str:
    if not found:
        return "<p class=small id=findings>none yet</p>"
    rows = "".join(
        f"<tr data-status='{E(f['status'])}'><td>{E(f['rule'])}"
        f"{' <span class=small>(not confirmed)</span>' if f['status'] != 'confirmed' else ''}</td>"
        f"<td>{_num(f['count'])}</td><td>{_num(f['case'])}</td><td>{E(f['detail'] or '')}</td>"
        f"<td><code class=hex>{E(f['input'][:96].hex(' '))}{'…' if len(f['input']) > 96 else ''}</code></td>"
        f"<td><code>{E(f['replay'] or '')}</code></td></tr>" for f in found)
    return ("<table id=findings><tr><th>rule</th><th>count</th><th>case</th><th>what</th>"
            f"<th>input</th><th>replay</th></tr>{rows}</table>")


def _check_cases(db, rid) -> str:
    rows = [read.typed(db, f"run {rid} case", r, (("seq", read.INT), ("id", read.STR),
                                                   ("verdict", read.STR), ("detail", read.STR + read.OR_NULL)))
            for r in db.query("SELECT seq, id, verdict, detail FROM cases WHERE run = ? ORDER BY "
                              "verdict = 'pass', seq", (rid,))]
    body = "".join(
        f"<tr><td class=id><a href='/runs/{rid}/cases/{int(seq)}'>{E(str(cid))}</a></td>"
        f"<td class='v {E(str(v).replace('-', ''))}'>{E(str(v))}</td><td class=small>"
        f"{E(str(detail or '')[:200])}</td></tr>" for seq, cid, v, detail in rows)
    return f"<h2>Cases (failures first)</h2><table>{body}</table>"


def check_case_page(db, run_id, seq):
    """A check case's page: the report site's own (conformance/report_site.py)."""
    run = check_export(db, run_id)
    seqs = [read.typed(db, f"run {run_id} case", r, (("seq", read.INT),))[0]
            for r in db.query("SELECT seq FROM cases WHERE run = ? ORDER BY seq", (run_id,))]
    if seq not in seqs:
        return None
    case = run["cases"][seqs.index(seq)]
    return case_page(run, case, f"/runs/{run_id}", "/")
