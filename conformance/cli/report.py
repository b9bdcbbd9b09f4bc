"""`report`: the runs of `check` (their --json files) as one offline site, a matrix of case ids
× runs with the regressions marked, and the same as JSON and JUnit for CI."""
from __future__ import annotations

import json
from pathlib import Path

import click

from . import cli
from .common import CliError, HtmlDir, OutputPath


def _load(path):
    from tetra_conformance.conformance.run_file import FileInputError, load_run
    try:
        return load_run(path)
    except FileInputError as exc:
        raise CliError(str(exc)) from None


def _from_db(db_path, ids):
    """Check runs of the results database as their reports; no ids: the last two finished
    runs of each board and target (oldest first: the newer is compared with the one before)."""
    from tetra_conformance.conformance.resultsdb import DBError, ResultsDB
    from tetra_conformance.conformance.resultsdb.check_runs import export
    from tetra_conformance.conformance.resultsdb.read import latest_check_runs
    bad = [i for i in ids if not i.isdigit()]
    if bad:
        raise CliError(f"with --db, RUNS are run ids (`tetra-conform runs` lists them), not {bad[0]!r}")
    try:
        db = ResultsDB(db_path, create=False)
        try:
            chosen = [int(i) for i in ids] or latest_check_runs(db)
            if not chosen:
                raise CliError(f"{db_path}: no finished check run to report")
            return [f"{db_path} run {i}" for i in chosen], \
                [_checked(export(db, i), f"{db_path} run {i}") for i in chosen]
        finally:
            db.close()
    except DBError as exc:
        raise CliError(str(exc)) from None


def _checked(data, where):
    """A run read from the database, held to the shape a --json file is (conformance/run_file.py)."""
    from tetra_conformance.conformance.run_file import check_run
    from tetra_conformance.spec.schema import SchemaError
    try:
        return check_run(data)
    except SchemaError as exc:
        raise CliError(f"{where}: not a check run as this tool writes one: {exc}") from None


@cli.command()
@click.argument("runs", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--db", "db_path", type=click.Path(dir_okay=False),
              help="Take the runs from this results database: RUNS are run ids (default: the last "
                   "two finished check runs of each board and target).")
@click.option("--html", "html_path", type=HtmlDir(),
              help="Folder for the site (index.html inside), or NAME.html (pages in NAME_files/).")
@click.option("--baseline", "baseline_path", type=click.Path(dir_okay=False),
              help="A run (--json) every run is compared with; default: the column to the left.")
@click.option("--junit", "junit_path", type=OutputPath(), help="JUnit XML: one suite per run.")
@click.option("--json", "json_path", type=OutputPath(),
              help="JSON: per run its name, causes, regressions and fixes.")
def report(runs, db_path, html_path, baseline_path, junit_path, json_path):
    """Compare runs of `check` (their --json reports, or runs of the results database with
    --db) as a matrix of cases × runs.

    Exit 0 nothing regressed (a single run without --baseline: no MUST case failed), 1 a
    regression (a failure), 2 a file that is not a check report or a bad argument."""
    from tetra_conformance.conformance.report_site import compare, write_site
    from tetra_conformance.conformance import causes

    if db_path:
        runs, data = _from_db(db_path, runs)
    elif not runs:
        raise click.UsageError("Missing argument 'RUNS...' (or --db FILE).", click.get_current_context())
    else:
        data = [_load(p) for p in runs]
    baseline = _load(baseline_path) if baseline_path else None
    if html_path:
        site = write_site(html_path, data, baseline)
        click.echo(f"wrote {site['index']}")
    else:
        marks = compare(data, baseline)
        from tetra_conformance.conformance.report_site import run_name
        from tetra_conformance.conformance.report_site import counts
        site = {"runs": [{"name": run_name(r), "summary": counts(r),
                          "causes": [{k: g[k] for k in ("rule", "text", "count", "cases", "steps")}
                                     for g in causes.group(r)],
                          "regressions": sorted(c for c, m in marks[i].items() if m == "regression"),
                          "fixed": sorted(c for c, m in marks[i].items() if m == "fixed")}
                         for i, r in enumerate(data)]}
    for i, (path, r) in enumerate(zip(runs, site["runs"])):
        s = r["summary"] or {}
        line = (f"run {i + 1} {path}: {r['name']}: {s.get('pass', 0)} passed, {s.get('fail', 0)} failed")
        if r["regressions"]:
            line += f", {len(r['regressions'])} REGRESSED"
        click.echo(line)
        for g in r["causes"][:5]:
            click.echo(f"  {g['text']}")
    if json_path:
        Path(json_path).write_text(json.dumps({"tool": "tetra-conform report",
                                               "baseline": baseline_path, "files": list(runs),
                                               **site}, indent=1))
    if junit_path:
        _write_junit(junit_path, runs, data, site)
    if any(r["regressions"] for r in site["runs"]):
        return 1
    if len(data) == 1 and baseline is None:
        return 1 if site["runs"][0]["summary"]["fail"] else 0
    return 0


def _write_junit(path, files, data, site):
    import xml.etree.ElementTree as ET
    root = ET.Element("testsuites", name="tetra-conform report")
    for f, run, info in zip(files, data, site["runs"]):
        regs = set(info["regressions"])
        cases = run["cases"]
        suite = ET.SubElement(root, "testsuite", name=f"{info['name']} ({f})", tests=str(len(cases)),
                              failures=str(sum(1 for c in cases if c["verdict"] == "fail")),
                              skipped=str(sum(1 for c in cases if c["verdict"] == "skipped")))
        for c in cases:
            tc = ET.SubElement(suite, "testcase", classname=f"{run.get('board')}.{c.get('section', '')}",
                               name=f"{c['id']} {c.get('title', '')}")
            if c["verdict"] == "fail":
                prefix = "REGRESSION: " if c["id"] in regs else ""
                ET.SubElement(tc, "failure", message=prefix + c.get("detail", ""))
            elif c["verdict"] == "skipped":
                ET.SubElement(tc, "skipped", message=c.get("detail", ""))
    from tetra_conformance.conformance.xml_out import write_xml
    write_xml(root, path)


@cli.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "json_path", type=OutputPath(), help="The coverage as JSON.")
def coverage(inputs, json_path):
    """Protocol coverage of check runs (their --json reports) or captures (.mcap): which
    commands, fields, range edges, answer FLAGs and faults they exercised. All inputs are of one
    board (the first one's).

    Exit 0 the coverage was read, 2 an input that cannot be read."""
    from tetra_conformance.captures.reader import CaptureError
    from tetra_conformance.conformance.coverage import from_capture, from_check_report

    cov = None
    for path in inputs:
        if str(path).endswith(".mcap"):
            try:
                cov = from_capture(path, cov)
            except CaptureError as exc:
                raise CliError(str(exc)) from None
            except OSError as exc:
                raise CliError(f"{path}: {exc.strerror or exc}") from None
        else:
            data = _load(path)
            if cov is not None and data.get("board") != cov.board:
                raise CliError(f"{path}: a {data.get('board')} run; the others are {cov.board}")
            cov = from_check_report(data, cov)
    data = cov.to_json()
    print_coverage(data)
    if json_path:
        Path(json_path).write_text(json.dumps(data, indent=1))
    return 0


def print_coverage(data, console=None):
    from rich.console import Console
    from rich.table import Table
    console = console or Console()
    t = data["totals"]
    table = Table(title=f"coverage of the {data['board']} board (revision {data['revision']})",
                  title_justify="left")
    for col in ("command", "requests", "answers", "fields (values seen; range edges min/max/below/above)"):
        table.add_column(col, overflow="fold")
    mark = {True: "✓", False: "·"}
    for code, e in data["commands"].items():
        fields = []
        for name, f in (e.get("fields") or {}).items():
            edges = f.get("edges")
            fields.append(f"{name} {f['values']}" + (
                " " + "".join(mark[edges[k]] for k in ("min", "max", "below", "above")) if edges else ""))
        answers = ", ".join(f"{k} {v}" for k, v in e["answers"].items())
        style = "" if e["requests"] else "dim"
        table.add_row(code, str(e["requests"]), answers, "; ".join(fields), style=style)
    console.print(table)
    faults = ", ".join(n for n, hit in data["faults"].items() if hit) or "none"
    console.print(f"commands {t['commands'][0]}/{t['commands'][1]}, fields {t['fields'][0]}/{t['fields'][1]}, "
                  f"range edges {t['range_edges'][0]}/{t['range_edges'][1]}, answer outcomes "
                  f"{', '.join(data['answer_outcomes']) or 'none'}; faults {t['faults'][0]}/{t['faults'][1]}"
                  f" ({faults})", highlight=False)
    if data["not_exercised"]:
        console.print(f"not exercised: {', '.join(data['not_exercised'])}", highlight=False)
