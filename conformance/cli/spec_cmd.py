"""`spec`: the protocol as the grammar knows it, printed from the declarations themselves."""
from __future__ import annotations

import json

import click
from rich.console import Console
from rich.table import Table

from tetra_conformance.spec import BOARDS, serial_grammar

from . import cli
from .common import OutputPath, grammar_errors, open_profile, profile_option, revision_option


def listing(revision, profile_path, boards):
    """Every command's description, serial then TCP, at one revision."""
    profile = open_profile(profile_path)
    out = []
    if any(b in BOARDS for b in boards):
        g = serial_grammar(revision or profile.revision, profile)
        for b in BOARDS:
            if b in boards:
                out += [c.describe() for c in g.commands[b].values()]
    if "tcp" in boards:
        from tetra_conformance.spec.tcp_module import tcp_grammar
        t = tcp_grammar(revision or profile.revision_for("tcp"))
        out += [c.describe() for c in t.commands.values()]
    return out


def _shape(d):
    r = d["response"]
    if r["kind"] == "binary":
        return f"binary, {r['words']} word(s)"
    if r["kind"] == "flag+payload":
        return "FLAG + " + ", ".join(f["name"] for f in r["fields"])
    return r["kind"] if r["kind"] != "flag" else f"FLAG (ok {r['ok_flag']})"


@cli.group(invoke_without_command=True)
@click.option("--json", "as_json", is_flag=True, help="Print the listing as JSON.")
@click.option("--board", type=click.Choice(["power", "drive", "tcp"]), multiple=True,
              help="Only these boards (repeatable).")
@profile_option
@revision_option
@click.pass_context
@grammar_errors
def spec(ctx, as_json, board, profile_path, revision):
    """List every command the grammar knows (board, code, revision, source, shapes)."""
    if ctx.invoked_subcommand:
        return
    rows = listing(revision, profile_path, board or ("power", "drive", "tcp"))
    if as_json:
        click.echo(json.dumps(rows, indent=1))
        return
    table = Table(title="TETRA-DS V protocol (printed from spec/)")
    for col in ("board", "code", "title", "request", "response", "revisions", "source"):
        table.add_column(col)
    for d in rows:
        req = d["request"]
        fields = ", ".join(f["name"] for f in req.get("fields", [])) or "-"
        extra = " (ext)" if d.get("extension") else ""
        table.add_row(d["board"], d["code"] + extra, d["title"], fields,
                      _shape(d) if "response" in d and "kind" in d["response"] else "-",
                      ", ".join(d["revisions"]), f"{d['section']} [{d['source']}]")
    Console(width=200).print(table)


@spec.command("export")
@click.option("--format", "fmt", type=click.Choice(["markdown", "json"]), default="markdown",
              show_default=True)
@click.option("-o", "--output", type=OutputPath(), help="Write here instead of stdout.")
@revision_option
@grammar_errors
def export(fmt, output, revision):
    """Print the protocol reference for a revision, from the grammar (default: the latest)."""
    from tetra_conformance.spec.export import export_json, export_markdown
    from tetra_conformance.spec.revisions import LATEST, NAMES
    from .common import CliError

    if revision and revision not in NAMES:
        raise CliError(f"unknown revision {revision!r}; known: {', '.join(NAMES)}")
    text = export_json(revision or LATEST) if fmt == "json" else export_markdown(revision or LATEST)
    if output:
        from pathlib import Path
        Path(output).write_text(text)
    else:
        click.echo(text, nl=False)


@spec.command("diff")
@click.argument("a")
@click.argument("b")
@click.option("--json", "as_json", is_flag=True, help="Print the changes as JSON.")
@click.option("--junit", "junit_path", type=OutputPath(), help="JUnit XML: a case per change.")
@click.option("--format", "fmt", type=click.Choice(["text", "github"]), default="text", show_default=True,
              help="github: workflow annotations (::error for unapproved breaks).")
@click.option("--approve", "approve_path", type=click.Path(dir_okay=False),
              help="Approval file (TOML [[approve]] change/why): listed breaks pass.")
@click.option("--docs", is_flag=True, help="Also list changes that do not touch the wire (titles, sources).")
@revision_option
def diff_cmd(a, b, as_json, junit_path, fmt, approve_path, docs, revision):
    """What changed from A to B, each change classified; exit 1 on an unapproved break.

    A and B: a revision (manual, 2024-01-25), a grammar file (`spec export --format json`), or a
    git ref of this project, optionally REF@REVISION."""
    from tetra_conformance.spec.diff import (ApprovalError, BREAKING, CLASSES, apply_approvals, diff,
                           load_approvals, unapproved_breaks)
    from tetra_conformance.spec.sources import SourceError, load_side
    from .common import CliError

    try:
        sa, la = load_side(a, revision)
        sb, lb = load_side(b, revision)
        approvals = load_approvals(approve_path) if approve_path else {}
    except (SourceError, ApprovalError) as exc:
        raise CliError(str(exc)) from None
    changes = diff(sa, sb, docs=docs)
    stale = apply_approvals(changes, approvals)
    breaks = unapproved_breaks(changes)
    if as_json:
        click.echo(json.dumps({"a": la, "b": lb, "changes": [c.to_json() for c in changes],
                               "unapproved_breaking": [c.id for c in breaks],
                               "stale_approvals": stale}, indent=1))
    elif fmt == "github":
        for c in changes:
            level = "error" if c in breaks else "warning" if c.klass == BREAKING else "notice"
            extra = f" (approved: {c.approved})" if c.approved else ""
            click.echo(f"::{level} title={c.klass} {c.id}::{c.detail}{extra}")
        for s in stale:
            click.echo(f"::warning title=stale approval::{s} matches no change between {la} and {lb}")
    else:
        out = Console()
        out.print(f"{la} -> {lb}: {len(changes)} change(s)", highlight=False)
        order = {k: i for i, k in enumerate(CLASSES)}
        if changes:
            table = Table()
            for col in ("class", "change", "detail"):
                table.add_column(col, overflow="fold")
            colour = {BREAKING: "red", "compatible-for-clients": "green",
                      "compatible-for-devices": "green", "no-wire-change": "dim"}
            for c in sorted(changes, key=lambda c: (order[c.klass], c.id)):
                label = f"[{colour[c.klass]}]{c.klass}[/]" + (" (approved)" if c.approved else "")
                table.add_row(label, c.id, c.detail + (f"\n[dim]approved: {c.approved}[/]" if c.approved else ""))
            out.print(table)
        for s in stale:
            out.print(f"[yellow]stale approval[/]: {s} matches no change", highlight=False)
        out.print(f"{len(breaks)} unapproved breaking change(s)", highlight=False)
    if junit_path:
        import xml.etree.ElementTree as ET
        suite = ET.Element("testsuite", name=f"spec diff {la} -> {lb}", tests=str(len(changes)),
                           failures=str(len(breaks)))
        for c in changes:
            case = ET.SubElement(suite, "testcase", name=c.id, classname=c.klass)
            if c in breaks:
                ET.SubElement(case, "failure", message=f"breaking: {c.detail}")
            elif c.approved:
                ET.SubElement(case, "system-out").text = f"approved: {c.approved}"
        ET.ElementTree(suite).write(junit_path, encoding="utf-8", xml_declaration=True)
    return 1 if breaks else 0
