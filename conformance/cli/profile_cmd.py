"""`profile learn` and `profile diff`: learn a device's dialect by asking it; compare profiles."""
from __future__ import annotations

import json
import os
import time

import click
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from . import cli
from .common import CliError, OutputPath, lifecycle_from, open_profile, start_options


@cli.group("profile")
def profile_group():
    """Learn a device's profile by asking it (`learn`); compare two profiles (`diff`).

    Exit codes: see each subcommand."""


@profile_group.command("learn")
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]))
@click.option("--target", default=None,
              help="A serial device or pyserial URL, HOST:PORT (tcp), or `reference` (our board, "
                   "served here with --reference-profile). Or start one with --target-cmd.")
@click.option("-o", "--output", type=OutputPath(), help="Write the profile here (default: stdout).")
@click.option("--force", is_flag=True, help="Overwrite an existing --output file.")
@click.option("--json", "json_path", type=OutputPath(), help="Every finding with its evidence, as JSON.")
@click.option("--no-motion", is_flag=True,
              help="Send nothing flagged as motion (BV 0;0, JOG 0;0): those settings stay undetermined.")
@click.option("--reference-profile", default=None, metavar="NAME|FILE",
              help="With --target reference: the profile our board is served with.")
@start_options
def learn(board, target, output, force, json_path, no_motion, reference_profile, target_cmd,
          start_timeout):
    """Probe BOARD at --target, changing nothing it stores, and write the profile it follows:
    the closest named profile as `base` plus only what differs, each with its evidence.

    Exit 0 profile written, 2 bad arguments, an existing --output without --force, a target
    that cannot be reached or stops answering (nothing is written), or an unwritable file."""
    from tetra_conformance.conformance.learn import LearnError, learn_serial, learn_tcp, render_profile
    from tetra_conformance.conformance.runner import TargetError, open_target
    from tetra_conformance.spec import default_profile, serial_grammar
    from tetra_conformance.spec.tcp_module import tcp_grammar

    if output and os.path.exists(output) and not force:
        raise CliError(f"{output}: exists; give --force to overwrite it")
    if target is None and target_cmd is None:
        raise CliError("give --target (a device, HOST:PORT or reference) or --target-cmd")
    if reference_profile and target != "reference":
        raise CliError("--reference-profile applies to --target reference only")
    life = lifecycle_from(target, (), target_cmd, None, start_timeout)
    shown = f"--target-cmd {target_cmd}" if target_cmd else target
    served = open_profile(reference_profile) if reference_profile else default_profile()
    base = default_profile()
    revision = served.revision_for(board)
    console = Console(stderr=True)
    t0 = time.monotonic()
    died = ""
    try:
        with open_target(board, target, served, revision, lifecycle=life) as (ctx, server), \
                Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                         console=console, transient=True) as bar:
            task = bar.add_task("", total=None)

            def progress(name, i, total):
                bar.update(task, description=f"probing: {name:22}", completed=i, total=total)
                if not console.is_terminal and name != "done":  # a log, a CI job: one line a step
                    console.print(f"probing {i + 1}/{total}: {name}", highlight=False)
            died = ""
            try:
                if board == "tcp":
                    # the newest revision's grammar: it knows every command a module may answer
                    findings = learn_tcp(ctx.link, tcp_grammar("2024-01-25"), base, no_motion, progress)
                else:
                    findings = learn_serial(board, ctx.link, serial_grammar(base.revision, base), base,
                                            no_motion=no_motion, progress=progress)
            finally:
                died = _death(ctx)   # (asked before the program is stopped)
    except TargetError as exc:
        raise CliError(f"target {shown}: {exc}") from None
    except LearnError as exc:
        raise CliError(f"target {shown}: {exc}{died}") from None
    except OSError as exc:
        raise CliError(f"target {shown}: the link failed while probing: {exc}{died}") from None
    if died:   # what it learned before is not its dialect, but a crash's: nothing is written
        raise CliError(f"target {shown}: {died.removeprefix('; ')} while probing; nothing written")
    took = time.monotonic() - t0
    text, base_name, comps, rows = render_profile(
        board, findings, shown, command=f"{took:.1f} s" + (", --no-motion" if no_motion else ""))
    if output:
        tmp = output + ".tmp"
        with open(tmp, "w") as fh:
            fh.write(text)
        os.replace(tmp, output)
    else:
        click.echo(text, nl=False)
    if json_path:
        with open(json_path, "w") as fh:
            json.dump({"board": board, "target": shown, "base": base_name,
                       "costs": {n: c.cost for n, c in comps.items()},
                       "findings": [f.to_json() for f in findings]}, fh, indent=1, default=str)
    _summary(rows, Console(stderr=not output))
    comp = comps[base_name]
    out = Console(stderr=not output)
    out.print(f"{board} at {shown}: base {base_name!r}, {comp.cost} setting line(s) differ, "
              f"{sum(1 for f in findings if f.setting and not f.determined) + len(comp.unsupported)} "
              f"not determined; {took:.1f} s" + (f"; written to {output}" if output else ""),
              highlight=False)
    return 0


def _death(ctx) -> str:
    """The program we started died: how, and what it said (else "")."""
    sup = getattr(ctx, "supervisor", None)
    if sup is None or not sup.exited():
        return ""
    return f"; the target program {sup.program.death().text}"


def _summary(rows, console):
    table = Table(title="learned", show_lines=False)
    for col in ("setting", "learned value", "evidence", "confidence"):
        table.add_column(col, overflow="fold")
    for r in rows:
        value = escape(r["value"]) if r["determined"] else "[yellow]not determined[/]"
        state = f"[dim]{escape(r['state'])}[/]"
        evidence = r["evidence"] if len(r["evidence"]) < 160 else r["evidence"][:157] + "..."
        table.add_row(escape(r["setting"]), f"{value}\n{state}", escape(evidence), r["confidence"])
    console.print(table)


@profile_group.command("diff")
@click.argument("a")
@click.argument("b")
@click.option("--json", "as_json", is_flag=True, help="{a, b, changes: [{setting, kind, a, b}]}.")
def diff(a, b, as_json):
    """Every setting profiles A and B (NAME or FILE) disagree on.

    Exit 0 the same, 1 they differ, 2 a profile that cannot be read."""
    from tetra_conformance.conformance.learn.diff import diff_profiles
    pa, pb = open_profile(a), open_profile(b)
    rows = diff_profiles(pa, pb)
    if as_json:
        click.echo(json.dumps({"a": a, "b": b, "changes": rows}, indent=1, default=str))
        return 1 if rows else 0
    out = Console()
    out.print(escape(f"profile {a} -> profile {b}: {len(rows)} difference(s)"), highlight=False)
    if rows:
        table = Table()
        for col in ("setting", "kind", a, b):
            table.add_column(escape(col), overflow="fold")
        for r in rows:
            tags = r.get("sources", {})
            table.add_row(r["setting"], r["kind"], _fmt(r["a"], r["setting"], tags.get("a")),
                          _fmt(r["b"], r["setting"], tags.get("b")))
        out.print(table)
    return 1 if rows else 0


def _fmt(v, key="", tags=""):
    from tetra_conformance.conformance.learn.profile_file import toml_value
    if v is None:
        return "-"
    text = v if isinstance(v, str) else toml_value(key.rsplit(".", 1)[-1], v)
    return escape(f"{text} {tags}" if tags else text)  # "[host]" is not a style
