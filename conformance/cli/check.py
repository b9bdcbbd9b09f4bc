"""`check`: run the conformance suite against a device and report, case by case."""
from __future__ import annotations

import json
from pathlib import Path

import click
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from . import cli
from .common import (CliError, HtmlDir, OutputPath, check_serial_target, lifecycle_from,
                     lifecycle_options, open_profile, profile_option, revision_option)
from .recording import recorded
from .serve import fault_option


@cli.command()
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]), required=False)
@click.option("--target", default="reference", show_default=True,
              help="reference, a serial device or pyserial URL, or HOST:PORT (tcp).")
@click.option("--junit", "junit_path", type=OutputPath(), help="JUnit XML report.")
@click.option("--json", "json_path", type=OutputPath(), help="JSON report with frames.")
@click.option("--html", "html_path", type=HtmlDir(),
              help="Offline HTML report: a folder, or NAME.html (its pages go in NAME_files/).")
@click.option("--label", default=None, help="Name of the device in reports (default: what VR answers, if it can).")
@click.option("--baseline", "baseline_path", type=click.Path(dir_okay=False),
              help="Accepted failures (a previous --json or a list of case ids): exit on regressions only.")
@click.option("--no-motion", is_flag=True, help="Skip every case that moves the robot.")
@click.option("--line-rate", is_flag=True, help="Reference target: pace it at 115200 baud.")
@click.option("--case", "only", multiple=True, metavar="ID", help="Run only these case ids (prefix match).")
@click.option("--reference-profile", default=None, metavar="NAME|FILE",
              help="With --target reference: serve our board with this profile, judge it by --profile "
                   "(does a board of this dialect follow that reading?).")
@click.option("-v", "--verbose", is_flag=True, help="Every case that did not pass, with its full detail.")
@lifecycle_options
@fault_option
@profile_option
@revision_option
@recorded("check", web=True, outputs=("--json", "--junit", "--html"),
          resumable=("board", "target", "label", "baseline_path", "no_motion", "line_rate", "only",
                     "faults", "profile_path", "revision", "reference_profile", "target_cmd",
                     "start_timeout", "restart_cmd", "restart_wait"))
def check(board, target, junit_path, json_path, html_path, label, baseline_path, no_motion, line_rate,
          only, reference_profile, verbose, target_cmd, start_timeout, restart_cmd, restart_wait,
          faults, profile_path, revision, rec):
    """Run the conformance suite for BOARD against a target (default: our reference board).

    A target that crashes, hangs or reboots fails the case it died in, with how (and, from a
    program started with --target-cmd, what it said: a sanitizer's error and its file:line);
    it is restarted (--target-cmd, --restart-cmd) and the later cases run, else they are
    skipped with the reason.

    Each case is recorded in the results database as it ends (`tetra-conform runs`); `--resume
    ID` runs the cases an interrupted run did not reach.

    Exit 0 no MUST case failed (with --baseline: nothing regressed), 1 failures (regressions),
    2 bad arguments or a target that cannot be reached."""
    import time
    from tetra_conformance.conformance import reports
    from tetra_conformance.conformance.reference_impl.faults import FaultError, check_faults
    from tetra_conformance.conformance.runner import (TargetError, cases_for, device_label,
                                                      open_target, run_cases)

    if board != "tcp":
        check_serial_target(target)
    life = lifecycle_from(target, faults, target_cmd, restart_cmd, start_timeout, restart_wait)
    profile = open_profile(profile_path)
    if reference_profile and (target != "reference" or target_cmd):
        raise CliError("--reference-profile applies to --target reference only")
    served = open_profile(reference_profile) if reference_profile else None
    revision = revision or profile.revision_for(board)
    try:
        check_faults(faults, board)
    except FaultError as exc:
        raise CliError(str(exc)) from None
    accepted = None
    if baseline_path:
        try:
            accepted = reports.load_baseline(baseline_path)
        except reports.BaselineError as exc:
            raise CliError(str(exc)) from None
    cases = [c for c in cases_for(board, profile, revision)
             if not only or any(c.id.startswith(o) for o in only)]
    if not cases:
        raise CliError(f"no case matches {', '.join(only)}")
    console = Console(stderr=True)
    meta = {"board": board, "target": f"--target-cmd {target_cmd}" if target_cmd else target,
            "revision": revision, "profile": profile.name,
            "reference_profile": served.name if served else None, "faults": list(faults),
            "label": label, "tool_version": reports.tool_version(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            **({"target_cmd": target_cmd} if target_cmd else {}),
            **({"restart_cmd": restart_cmd} if restart_cmd else {})}
    sec = profile.board(board)
    meta["limits"] = {"response_timeout_ms": sec.get("response_timeout_ms", 1000 if board == "tcp" else 100),
                      "inter_byte_timeout_ms": sec.get("inter_byte_timeout_ms", 50)}
    cases = rec.check_cases(cases, meta)  # the results database (a resumed run: the cases left)
    restore_log = {}
    t_start = time.monotonic()
    try:
        with open_target(board, target, profile, revision, faults, line_rate,
                         served_profile=served, lifecycle=life) as (ctx, server), \
                Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                         console=console, transient=True) as bar:
            ctx.no_motion = no_motion
            if meta["label"] is None:
                meta["label"] = device_label(ctx)
            task = bar.add_task("", total=len(cases))

            def progress(case, result):
                if result is None:
                    bar.update(task, description=f"{case.id:14}")
                    return
                bar.advance(task)
                d = result.death
                if d is not None:   # said as it happens (on stderr): a restart takes a while
                    after = "restarted" if d.restarted else "back" if d.recovered else "not restarted"
                    console.print(f"{case.id}: {escape(d.text)} ({after})", highlight=False,
                                  style="red", soft_wrap=True)
            results, restored = run_cases(ctx, cases, server, revision, no_motion,
                                          rec.check_progress(progress), restore_log)
            meta["bytes"] = {"sent": ctx.link.bytes_sent, "received": ctx.link.bytes_received}
    except TargetError as exc:
        raise CliError(f"target {meta['target']}: {exc}") from None
    meta["deaths"] = [r.death.to_json() for r in results if r.death is not None]
    meta["restored"] = restored
    meta["restore_warnings"] = restore_log.get("warnings", [])
    meta["restore_frames"] = [e.to_json() for e in restore_log.get("frames", [])]
    meta["duration_s"] = round(time.monotonic() - t_start, 3)
    results, meta = rec.check_whole(results, meta)
    report = reports.to_json(results, meta)
    rec.check_report(report)  # the database's copy of the run is this report

    if verbose:
        _print_table(results)
    else:
        _print_lines(results)
    s = reports.summary(results)
    if json_path:
        Path(json_path).write_text(json.dumps(report, indent=1))
    if junit_path:
        reports.write_junit(junit_path, results, meta)
    if html_path:
        reports.write_html(html_path, results, meta)
    out = Console(soft_wrap=not Console().is_terminal)   # a log: whole lines, never cut
    for w in meta["restore_warnings"]:
        out.print(f"[yellow]warning: {w}[/]", highlight=False)
    _print_causes(out, reports.to_json(results, meta))
    again = [r for r in results if r.judged_again]
    if again:   # (transport/stall.py: what a stall of this host could explain is judged again)
        out.print(f"judged again: {len(again)} case(s) whose verdict a stall of the host could explain "
                  f"(up to {max(max(r.judged_again) for r in again):.0f} ms while waiting); "
                  f"{sum(r.not_judged for r in again)} not judged", highlight=False)
    out.print(f"{len(results)} cases: {s['pass']} passed, {s['fail']} failed, "
              f"{s['non-strict']} non-strict, {s['skipped']} skipped"
              + _deaths_line(meta["deaths"]), highlight=False)
    if accepted is not None:
        diff = reports.compare(results, accepted)
        for key, label in (("new_failures", "new failures"), ("fixed", "fixed"),
                           ("known_failures", "known failures")):
            out.print(f"{label}: {', '.join(diff[key]) or 'none'}", highlight=False)
        return 1 if diff["new_failures"] else 0
    return 1 if s["fail"] else 0


COLOUR = {"pass": "green", "fail": "red", "non-strict": "yellow", "skipped": "dim"}


def _print_lines(results):
    """One line per case that failed: verdict, id, level, what went wrong (cut to the width)."""
    out = Console(soft_wrap=True)
    for r in results:
        if r.verdict not in ("fail", "non-strict"):
            continue
        text = f"{r.verdict.upper() if r.verdict == 'fail' else 'SHOULD':6} {r.case.id:24} {r.case.level:6} "
        detail = " ".join(r.detail.split())
        width = max(40, out.width - len(text) - 1)
        if out.is_terminal and len(detail) > width:   # a terminal: one screen line each
            detail = detail[:width - 1] + "…"
        out.print(f"[{COLOUR[r.verdict]}]{text}[/]{escape(detail)}", highlight=False)


def _deaths_line(deaths):
    if not deaths:
        return ""
    restarted = sum(d["restarted"] for d in deaths)
    back = sum(d["recovered"] for d in deaths)
    lost = len(deaths) - restarted - back
    how = [f"{restarted} restarted" if restarted else "", f"{back} came back" if back else "",
           f"{lost} not restarted" if lost else ""]
    return f"; the target went away {len(deaths)} time(s): {', '.join(h for h in how if h)}"


def _print_causes(out, run):
    """The closing summary: causes of failure, deaths first (as pytest's short summary), and
    why cases were skipped."""
    from tetra_conformance.conformance import causes
    groups = causes.group(run)
    if groups:
        out.print(f"[bold]{len(groups)} cause{'s' if len(groups) != 1 else ''} of failure"
                  f"{', deaths first' if any(g['deaths'] for g in groups) else ''}:[/]", highlight=False)
        for g in groups:
            restarted = sum(1 for d in run.get("deaths", []) if d["case"] in g["cases"] and d["restarted"])
            tail = f" (restarted {restarted})" if restarted else ""
            if g["deaths"] and not g["death"]:
                tail += f" ({g['deaths']} of them a death)"
            mark = "[red]died[/] " if g["death"] else ""
            out.print(f"  {mark}x{g['count']}: {escape(g['summary'])}{tail}", highlight=False)
    skipped: dict = {}
    for c in run.get("cases", []):
        if c["verdict"] == "skipped":
            skipped[c["detail"]] = skipped.get(c["detail"], 0) + 1
    for reason, n in sorted(skipped.items(), key=lambda x: -x[1])[:3]:
        out.print(f"  [dim]skipped x{n}: {escape(reason)}[/]", highlight=False)
    if len(skipped) > 3:
        out.print(f"  [dim]skipped: {len(skipped) - 3} more reason(s) (--json lists every case)[/]",
                  highlight=False)


def _print_table(results):
    table = Table(show_lines=False)
    for col in ("id", "level", "verdict", "case / detail"):
        table.add_column(col, overflow="fold")
    colour = {"pass": "green", "fail": "red", "non-strict": "yellow", "skipped": "dim"}
    for r in results:
        if r.verdict == "pass":
            continue
        table.add_row(r.case.id, r.case.level, f"[{colour[r.verdict]}]{r.verdict}[/]",
                      f"{r.case.title}\n[dim]{r.detail}[/]")
    if table.row_count:
        Console().print(table)
