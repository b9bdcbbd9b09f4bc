"""`spec`: the protocol as the grammar knows it, printed from the declarations themselves."""
from __future__ import annotations

import json

import click
from rich.console import Console
from rich.table import Table

from spec import BOARDS, serial_grammar

from . import cli
from .common import grammar_errors, open_profile, profile_option, revision_option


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
        from spec.tcp_module import tcp_grammar
        t = tcp_grammar(revision or profile.get("tcp", "revision", profile.revision))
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
