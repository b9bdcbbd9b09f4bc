"""`runs` (the runs in the results database), `runs show ID`, and `web` (their pages)."""
from __future__ import annotations

import json

import click

from . import cli
from .common import CliError


def _open(db_path):
    from tetra_conformance.conformance.resultsdb import DBError, ResultsDB, default_path
    path = db_path or default_path()
    try:
        return ResultsDB(path, create=False)
    except DBError as exc:
        raise CliError(str(exc)) from None


def _db_option(f):
    return click.option("--db", "db_path", type=click.Path(dir_okay=False), default=None,
                        help="Results database (default: $TETRA_DB, else ./tetra-results.sqlite).")(f)


def _guard(fn):
    """A database that turns out bad while it is read: one line, exit 2."""
    import functools

    @functools.wraps(fn)
    def wrapper(*a, **kw):
        from tetra_conformance.conformance.resultsdb import DBError
        try:
            return fn(*a, **kw)
        except DBError as exc:
            raise CliError(str(exc)) from None
    return wrapper


def _print_columns(rows, right=()):
    """Plain columns, never wrapped (a run's line is copied and grepped as it is)."""
    clean = [[_cut(" ".join(str(c).split())) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in clean) for i in range(len(clean[0]))]
    for row in clean:
        cells = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))]
        click.echo("  ".join(cells).rstrip())


def _cut(text, n=60):
    return text if len(text) <= n else text[:n - 1] + "…"


def _public(run):
    drop = ("pid", "host", "pid_start", "heartbeat", "state")
    return {k: v for k, v in run.items() if k not in drop}


@cli.group(invoke_without_command=True)
@_db_option
@click.option("--board", type=click.Choice(["power", "drive", "tcp"]), help="Only this board's runs.")
@click.option("--last", type=click.IntRange(1), help="Only the last N runs.")
@click.option("--json", "as_json", is_flag=True, help="As JSON.")
@click.pass_context
@_guard
def runs(ctx, db_path, board, last, as_json):
    """The runs recorded in the results database: check, fuzz, replay and clientcheck, oldest
    first. A run whose process is gone before it ended reads as interrupted.

    Exit 0 listed, 2 a database that cannot be read."""
    if ctx.invoked_subcommand is not None:
        ctx.obj = {"db_path": db_path}
        return 0
    from tetra_conformance.conformance.resultsdb import read
    db = _open(db_path)
    try:
        rows = read.list_runs(db, board=board, last=last)
    finally:
        db.close()
    if as_json:
        click.echo(json.dumps([dict(_public(r), summary_text=read.summary_text(r)) for r in rows],
                              indent=1))
        return 0
    if not rows:
        click.echo(f"no runs in {db.path}")
        return 0
    head = ("id", "kind", "board", "target", "device", "profile", "faults", "started", "status",
            "cases", "summary")
    table = [head]
    for r in rows:
        status = r["status"] + (f" ({r['exit_code']})" if isinstance(r.get("exit_code"), int) else "")
        cases = f"{r.get('done') or 0:,}" + (f"/{r['total']:,}" if isinstance(r.get("total"), int) else "")
        table.append((str(r["id"]), str(r["kind"]), str(r.get("board") or ""), str(r.get("target") or ""),
                      str(r.get("label") or "-"), str(r.get("profile") or ""), ",".join(map(str, r.get("faults") or [])) or "-",
                      str(r.get("started") or ""), status, cases, read.summary_text(r)))
    _print_columns(table, right=(0, 9))
    for r in rows:
        if r["status"] == "interrupted" and r["kind"] in ("check", "fuzz"):
            click.echo(f"run {r['id']} was interrupted: tetra-conform {r['kind']} --resume {r['id']}"
                       + (f" --db {db_path}" if db_path else ""))
    return 0


@runs.command()
@click.argument("run_id", type=int, metavar="ID")
@_db_option
@click.option("--json", "as_json", is_flag=True, help="As JSON (a check run: its --json report too).")
@click.pass_context
@_guard
def show(ctx, run_id, db_path, as_json):
    """One run: what was run, how it ended, its causes of failure and findings.

    Exit 0 shown, 2 no such run or a database that cannot be read."""
    from tetra_conformance.conformance.resultsdb import read
    db_path = db_path or (ctx.obj or {}).get("db_path")
    db = _open(db_path)
    try:
        run = read.get_run(db, run_id)
        found = read.findings(db, run_id, limit=1000)
        causes = read.causes_so_far(db, run_id)
        report = None
        if run["kind"] == "check":
            from tetra_conformance.conformance.causes import group
            from tetra_conformance.conformance.resultsdb.check_runs import export
            report = export(db, run_id)
            causes = [(g["text"], g["count"]) for g in group(report)]
    finally:
        db.close()
    if as_json:
        click.echo(json.dumps({**_public(run), "findings": [
            dict(f, input=f["input"].hex(" ")) for f in found],
            **({"report": report} if report is not None else {})}, indent=1, default=str))
        return 0
    p = lambda k, v: click.echo(f"{k:>10}: {v}")  # noqa: E731
    p("run", f"{run['id']} ({run['kind']})")
    for k in ("board", "target", "label", "profile", "revision"):
        if run.get(k) is not None:
            p(k, run[k])
    p("faults", ", ".join(map(str, run.get("faults") or [])) or "none")
    if run.get("seed") is not None:
        p("seed", run["seed"])
    p("tool", f"tetra-conformance {run.get('tool_version')}")
    p("started", run.get("started"))
    p("ended", run.get("ended") or "-")
    p("status", run["status"] + (f", exit {run['exit_code']}" if isinstance(run.get("exit_code"), int) else "")
      + (f", resumed {run['resumed']}x" if run.get("resumed") else ""))
    total = f" of {run['total']:,}" if isinstance(run.get("total"), int) else ""
    p("cases", f"{run.get('done') or 0:,}{total} in {run.get('elapsed_s') or 0:.1f} s")
    p("summary", read.summary_text(run))
    p("command", run.get("command"))
    if run.get("error") and run["status"] != "done":
        p("error", run["error"])
    if causes:
        click.echo("causes of failure:")
        for text, n in causes[:10]:
            click.echo(f"  {text}" if run["kind"] == "check" else f"  {n:,} case(s): {text}")
    if found:
        click.echo("findings:")
        for f in found[:50]:
            click.echo(f"  {f['rule']} x{f['count']}: {f['detail']}"
                       + (f" (case {f['case']})" if f["case"] is not None else "")
                       + ("" if f["status"] == "confirmed" else " [not confirmed]"))
            click.echo(f"    input: {f['input'][:64].hex(' ')}")
            if f["replay"]:
                click.echo(f"    replay: {f['replay']}")
    if run["status"] == "interrupted" and run["kind"] in ("check", "fuzz"):
        click.echo(f"resume: tetra-conform {run['kind']} --resume {run['id']}"
                   + (f" --db {db_path}" if db_path else ""))
    elif run["kind"] == "check" and run["status"] == "done":
        click.echo(f"report: tetra-conform report --db {db_path or db.path} {run['id']} --html site/")
    return 0


@cli.command()
@_db_option
@click.option("--listen", default="127.0.0.1:8642", show_default=True, metavar="HOST:PORT",
              help="Where to serve (loopback unless told; port 0: any free port).")
@click.option("--parent", type=int, hidden=True, help="End when this process is gone (--web).")
@_guard
def web(db_path, listen, parent):
    """Serve the pages of the runs in the results database: each run's progress, rate, causes
    of failure, findings and response times; a running run's page updates itself.

    Exit 0 stopped (Ctrl-C), 2 a database that cannot be read or an address in use."""
    from .recording import _web_value
    host, port = _web_value(listen)
    try:
        from tetra_conformance.conformance.web.app import make_app
        from tetra_conformance.conformance.web.server import WebError, bind, serve
    except ImportError as exc:
        raise CliError(f"the pages need the web extra ({exc.name} is missing): "
                       f"pip install 'tetra-conformance[web]'") from None
    try:
        app = make_app(db_path or _default())
    except ImportError as exc:
        raise CliError(f"the pages need the web extra ({exc.name} is missing): "
                       f"pip install 'tetra-conformance[web]'") from None
    try:
        sock = bind(host, port)
    except WebError as exc:
        raise CliError(str(exc)) from None

    def ready(addr):
        h, p = addr[0], addr[1]
        click.echo(f"serving http://{'[' + h + ']' if ':' in h else h}:{p}/", nl=True)
        import sys
        sys.stdout.flush()
    try:
        serve(app, sock, parent, ready)
    except KeyboardInterrupt:  # (and SIGTERM): stopping a page server is how it ends
        pass
    return 0


def _default():
    from tetra_conformance.conformance.resultsdb import default_path
    return default_path()
