"""`fuzz`: a campaign against a board or the TCP module, every answer judged by the grammar;
`fuzz --replay FILE` reproduces one finding."""
from __future__ import annotations

import json
from pathlib import Path

import click
from rich.console import Console
from rich.progress import Progress, TextColumn, TimeElapsedColumn

from tetra_conformance.fuzz.campaign import SHRINK_TRIES

from . import cli
from .cluster_opts import fuzz_cluster_options
from .common import (CliError, OutputPath, grammar_errors, lifecycle_from, lifecycle_options, open_profile,
                     profile_option, revision_option)
from .recording import recorded
from .serve import fault_option


def _parts(board, target, profile, revision, faults, allow_motion, allow_writes, line_rate,
           lifecycle=None):
    from tetra_conformance.fuzz.endchecks import end_checks
    from tetra_conformance.fuzz.generate import SerialGenerator, TcpGenerator
    from tetra_conformance.fuzz.openers import opener_for
    from tetra_conformance.fuzz.oracle import SerialOracle, TcpOracle
    from tetra_conformance.fuzz.targets import TargetError
    from tetra_conformance.spec import serial_grammar
    from tetra_conformance.spec.tcp_module import tcp_grammar

    ours = target in ("reference", "model") and (lifecycle is None or lifecycle.target_cmd is None)
    # our own boards may be moved and rewritten; a real one only when told
    motion = allow_motion or ours
    writes = allow_writes or ours
    try:
        opener = opener_for(board, target, profile, revision, faults, line_rate, lifecycle)
    except TargetError as exc:
        raise CliError(str(exc)) from None
    if board == "tcp":
        g = tcp_grammar(revision)
        return opener, TcpOracle(g, profile), TcpGenerator(g, profile, motion, writes), \
            end_checks(board, motion, writes)
    g = serial_grammar(revision, profile)
    try:
        gen = SerialGenerator(g, board, profile, motion, writes, real_link=target != "model")
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return opener, SerialOracle(g, board, profile), gen, end_checks(board, motion, writes)


@cli.command()
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]), required=False)
@click.option("--target", default="reference", show_default=True,
              help="reference (our board on a pty / our module on a local port), model (our board "
                   "in-process, simulated time), a serial device or pyserial URL, or HOST:PORT.")
@click.option("--cases", type=click.IntRange(1), default=2000, show_default=True, help="Inputs to send.")
@click.option("--duration", type=click.FloatRange(0, min_open=True), help="Run this many seconds instead.")
@click.option("--seed", type=int, default=0, show_default=True, help="Same seed, same inputs.")
@click.option("--findings", "findings_dir", default="fuzz-findings", show_default=True,
              type=click.Path(file_okay=False), help="Where finding files are written.")
@click.option("--max-findings", type=click.IntRange(1), default=10, show_default=True,
              help="Stop after this many distinct findings.")
@click.option("--shrink-tries", type=click.IntRange(0), default=None, metavar="N",
              help=f"Try at most N smaller inputs per finding (default: {SHRINK_TRIES['link']} on a "
                   f"real link, {SHRINK_TRIES['stopped']} when the target stopped, "
                   f"{SHRINK_TRIES['model']} on the model).")
@click.option("--json", "json_path", type=OutputPath(), help="JSON summary.")
@click.option("--html", "html_path", type=OutputPath(),
              help="Offline HTML page: findings, findings against executions, commands × mutation kinds.")
@click.option("--coverage", "show_coverage", is_flag=True,
              help="Print the protocol coverage of the campaign (also in --json).")
@click.option("--replay", "replay_path", type=click.Path(dir_okay=False),
              help="Reproduce one finding file instead of running a campaign.")
@click.option("--allow-motion", is_flag=True, help="Real hardware: also send commands that move the robot.")
@click.option("--allow-writes", is_flag=True,
              help="Real hardware: also send commands that write parameters or flash.")
@click.option("--line-rate", is_flag=True, help="Reference target: pace it at 115200 baud.")
@click.option("--stop-on-saturation", is_flag=True,
              help="Stop once most cases (80 %, after 30) fail the same way: fix that first.")
@lifecycle_options
@fault_option
@profile_option
@revision_option
@grammar_errors
@fuzz_cluster_options
@recorded("fuzz", web=True, outputs=("--json", "--html", "--coverage"),
          resumable=("board", "target", "cases", "duration", "seed", "findings_dir", "max_findings",
                     "allow_motion", "allow_writes", "line_rate", "stop_on_saturation", "faults",
                     "profile_path", "revision", "target_cmd", "start_timeout", "restart_cmd",
                     "restart_wait", "shrink_tries"), not_recorded=("replay_path", "--replay"))
def fuzz(board, target, cases, duration, seed, findings_dir, max_findings, shrink_tries, json_path, html_path,
         show_coverage, replay_path, allow_motion, allow_writes, line_rate, stop_on_saturation,
         target_cmd, start_timeout, restart_cmd, restart_wait, faults, profile_path, revision,
         rec, workers=None, scheduler=None, dashboard=False):
    """Fuzz BOARD: grammar-made inputs and mutations, every answer checked against the grammar.
    A target that dies is a finding (one per crash site, or per way it went away); with
    --target-cmd or --restart-cmd it is restarted and the campaign goes on.

    Each case is recorded in the results database as it ends (`tetra-conform runs`); `--resume
    ID` goes on with an interrupted campaign from its first unfinished case.

    Exit 0 nothing found, 1 findings (or a reproduced finding), 2 bad input or target."""
    from tetra_conformance.conformance.reference_impl.faults import FaultError, check_faults
    from tetra_conformance.fuzz.campaign import Campaign, read_finding, replay_command
    from tetra_conformance.fuzz.targets import TargetError

    if board != "tcp":
        from .common import check_serial_target
        check_serial_target(target)
    profile = open_profile(profile_path)
    revision = revision or profile.revision_for(board)
    recorded = None
    if replay_path:
        try:
            recorded, inp = read_finding(replay_path)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        if recorded.get("board") != board:
            raise CliError(f"{replay_path} is a finding on the {recorded.get('board')} board, not {board}")
        if not faults and target in ("reference", "model") and not target_cmd:
            faults = tuple(recorded.get("faults") or ())
        revision = recorded.get("revision") or revision
    try:
        check_faults(faults, board)
    except FaultError as exc:
        raise CliError(str(exc)) from None
    life = lifecycle_from(target, faults, target_cmd, restart_cmd,
                          start_timeout, restart_wait)
    if (workers or scheduler) and (target_cmd or restart_cmd):
        raise CliError("--target-cmd and --restart-cmd do not shard yet: run without "
                       "--workers/--scheduler")
    if (workers or scheduler) and recorded is None:  # sharded over a Dask cluster
        from .fuzz_cluster import run_on_cluster
        rec.sharded({"board": board, "target": target, "faults": list(faults), "profile": profile.name,
                     "revision": revision, "seed": seed}, cases)
        return run_on_cluster(
            parts=_parts, board=board, target=target, profile=profile, revision=revision,
            faults=faults, allow_motion=allow_motion, allow_writes=allow_writes, line_rate=line_rate,
            seed=seed, cases=cases, duration=duration, findings_dir=findings_dir,
            max_findings=max_findings, json_path=json_path, workers=workers, scheduler=scheduler,
            dashboard=dashboard, out=Console(), console=Console(stderr=True),
            meta={"board": board, "target": target, "faults": list(faults), "profile": profile.name,
                  "revision": revision, "tool": "tetra-conform fuzz",
                  **({"shrink_budget": shrink_tries} if shrink_tries is not None else {})})
    opener, oracle, gen, ends = _parts(board, target, profile, revision, faults, allow_motion,
                                       allow_writes, line_rate, life)
    cov = None
    if html_path or show_coverage:  # count what was tried (the page's heatmap, the coverage)
        from tetra_conformance.conformance.coverage import Coverage
        from tetra_conformance.conformance.fuzz_report import AnswerTally, Tally
        cov = Coverage(board, revision, profile)
        cov.faults.update(faults)
        cov.sources.append(f"fuzz {target} seed {seed}")
        gen = Tally(gen, cov)
        oracle = AnswerTally(oracle, gen)
    meta = {"board": board, "target": target, "faults": list(faults), "profile": profile.name,
            "revision": revision, "tool": "tetra-conform fuzz",
            **({"target_cmd": target_cmd} if target_cmd else {}),
            **({"restart_cmd": restart_cmd} if restart_cmd else {}),
            **({"shrink_budget": shrink_tries} if shrink_tries is not None else {})}
    console = Console(stderr=True)
    out = Console()
    if recorded is not None:
        from tetra_conformance.spec import GrammarError
        try:
            return _replay(recorded, inp, opener, oracle, ends, board, out)
        except GrammarError as exc:  # the file names a command this board does not have
            raise CliError(f"{replay_path}: {exc}") from None

    # the results database listens to every case; a resumed campaign goes on where it was
    on_case, point = rec.fuzz_begin(dict(meta, seed=seed), cases, duration, model=target == "model")
    with Progress(TextColumn("{task.description}"), TimeElapsedColumn(), console=console,
                  transient=True) as bar:
        task = bar.add_task("starting")
        if point is not None and point.rebuilt:
            opener = _rebuilt(point, bar, task, opener, _parts(board, target, profile, revision, faults,
                                                               allow_motion, allow_writes, line_rate),
                              board, seed)

        def progress(s, elapsed):
            bar.update(task, description=_progress_line(s, elapsed, cases, duration))
        campaign = Campaign(board=board, opener=opener, oracle=oracle, generator=gen, seed=seed,
                            cases=cases, duration=duration, findings_dir=findings_dir,
                            max_findings=max_findings, meta=meta, progress=progress, end_checks=ends,
                            stop_on_saturation=stop_on_saturation, on_case=on_case, resume=point)
        try:
            s = campaign.run()
        except TargetError as exc:  # only its first connection: later losses are findings
            raise CliError(f"target {target}: {exc}") from None
    summary = {
        **({"coverage": cov.to_json()} if show_coverage else {}),
        **meta, "seed": seed, "cases": s.cases, "seconds": round(s.seconds, 3),
        "exec_per_s": round(s.exec_per_s, 1), "kinds": s.kinds,
        "unconfirmed": [{"rule": f.rule, "detail": f.detail, "case": f.case, "why": f.why,
                         "count": f.count} for f in s.unconfirmed],
        "judged_again": s.judged_again,
        "bytes": {"sent": s.bytes_out, "received": s.bytes_in},
        "stopped": s.stopped or None, "restarts": s.restarts,
        "saturation": _saturation_json(s),
        "withheld": {code: {"inputs": n, "allowed_by": flag} for code, (n, flag) in s.withheld.items()}}
    rec.fuzz_report(s, summary, campaign)  # the database keeps this; its findings are rows
    _print_summary(out, s, seed, board, meta)
    if show_coverage:
        from .report import print_coverage
        print_coverage(cov.to_json(), out)
    if json_path:
        Path(json_path).write_text(json.dumps({**summary, "findings": [
            {"rule": f.rule, "detail": f.detail, "count": f.count, "case": f.case,
             "input_hex": f.input.data.hex(" "), "length": len(f.input),
             "original_length": f.original_length, "file": f.path,
             **({"death": f.death} if f.death else {}),
             "replay": replay_command(board, f.path, meta) if f.path else None}
            for f in s.findings]}, indent=1))
    if html_path:
        from tetra_conformance.conformance.fuzz_report import write_html
        write_html(html_path, s, meta, gen.counts, seed)
    return 1 if s.findings else 0


def _rebuilt(point, bar, task, opener, parts, board, seed):
    """A resumed campaign on the model: the model brought to where the killed campaign left it
    (fuzz/resume.py), and handed to the campaign that goes on."""
    from tetra_conformance.fuzz.resume import HandOver, rebuild_model
    _, oracle, gen, _ = parts
    n = point.first_case

    def progress(s, elapsed):
        bar.update(task, description=f"rebuilding the model's state: case {s.cases:,} of {n:,}")
    return HandOver(opener, rebuild_model(board, opener, oracle, gen, seed, n, progress))


def _progress_line(s, elapsed, total, duration):
    rate = s.cases / max(elapsed, 1e-9)
    if duration is not None:
        done, eta = f"{elapsed:.0f}/{duration:.0f} s", max(0.0, duration - elapsed)
    else:
        done, eta = f"{s.cases}/{total} cases", (total - s.cases) / rate if rate else 0.0
    return (f"{done}, {rate:,.0f} exec/s, ETA {eta:.0f} s, {len(s.findings)} finding(s)"
            + (f", {s.restarts} restart(s)" if s.restarts else ""))


def _saturation_json(s):
    sat = s.saturation()
    return {"share": round(sat[0], 3), "cause": sat[1]} if sat else None


def _print_summary(out, s, seed, board, meta=None):
    from tetra_conformance.fuzz.campaign import replay_command
    p = lambda text: out.print(text, highlight=False, soft_wrap=True)  # noqa: E731 (never wrapped: copied as is)
    p(f"{s.cases} cases in {s.seconds:.1f} s ({s.exec_per_s:,.0f} exec/s), seed {seed}: "
      f"{len(s.findings)} finding(s)" + (f"; the target was restarted {s.restarts} time(s)"
                                         if s.restarts else ""))
    if s.stopped:
        p(f"  stopped: {s.stopped}")
    sat = s.saturation()
    if sat and sat[0] >= 0.5:
        p(f"  [bold yellow]{sat[0] * 100:.0f} % of cases: {sat[1]} — fix this first[/]")
    if s.judged_again:
        settled = sum(1 for j in s.judged_again if j["settled"])
        p(f"  judged again: {len(s.judged_again)} input(s) whose answer a stall of the host could "
          f"explain (up to {max(max(j['host_stall_ms']) for j in s.judged_again):.0f} ms while waiting); "
          f"{settled} judged on sound evidence")
    for f in s.unconfirmed:
        p(f"  [yellow]not confirmed[/]: {f.rule}: {f.detail} (case {f.case}"
          + (f", x{f.count}" if f.count > 1 else "") + f"): {f.why}, so it is not counted"
          + (f"\n    file: {f.path}" if f.path else ""))
    for f in s.findings:
        p(f"  [red]{f.rule}[/] x{f.count}: {f.detail}" + (f" (input {f.case})" if f.before else ""))
        p(f"    input ({len(f.input)} bytes, from {f.original_length}): {_show(f.input)}")
        for i, before in enumerate(f.before[-3:]):
            p(f"    before it: {_show_json(before)}")
        if f.path:
            p(f"    file: {f.path}\n    replay: {replay_command(board, f.path, meta)}")
    if s.withheld:
        total = sum(n for n, _ in s.withheld.values())
        by_flag = {}
        for code, (n, flag) in sorted(s.withheld.items()):
            by_flag.setdefault(flag, []).append(f"{code} x{n}")
        p(f"  withheld from hardware: {total} input(s) not sent: "
          + "; ".join(f"{', '.join(v)} ({flag} sends them)" for flag, v in by_flag.items()))


def _show(inp):
    if inp.kind == "connections":
        return f"{inp.base} connection(s) opened and closed, then a new one"
    data = inp.data
    if data and all(32 <= b < 127 for b in data):
        text = data.decode()
        return text[:96] + ("…" if len(text) > 96 else "")
    return data.hex(" ")[:96]


def _show_json(d):
    from tetra_conformance.fuzz.inputs import FuzzInput
    return _show(FuzzInput.from_json(d))


def _replay(recorded, inp, opener, oracle, ends, board, out):
    from tetra_conformance.fuzz.campaign import Campaign
    from tetra_conformance.fuzz.oracle import Problem
    from tetra_conformance.fuzz.targets import Babbling, TargetError
    from tetra_conformance.spec.rules import Rule

    rule = recorded.get("rule")
    check = None
    if inp.kind == "end-check":
        check = next((c for c in ends if c.__name__ == inp.base), None)
        if check is None:
            raise CliError(f"the end check {inp.base!r} does not run here (is --allow-motion needed?)")
    try:
        target = opener.open()
    except TargetError as exc:
        raise CliError(str(exc)) from None
    campaign = Campaign(board=board, opener=opener, oracle=oracle, generator=None)
    try:
        if check is not None:
            problems = campaign.end_check(target, check)
        else:
            problems, *_ = campaign.case(target, inp, thorough=True)
    except Babbling as exc:  # a finding of its own: the target answers past all it was asked
        problems = [Problem(Rule.BABBLING, str(exc))]
    except TargetError as exc:
        raise CliError(f"target: {exc}") from None
    finally:
        opener.close(target)
    site = (recorded.get("death") or {}).get("site") if isinstance(recorded.get("death"), dict) else None
    same = [p for p in problems if p.rule == rule and (site is None or p.key == site)]
    if same and not same[0].stall:
        out.print(f"reproduced: {rule}: {same[0].detail}", highlight=False, soft_wrap=True)
        return 1
    if same:   # every try in doubt: the host, not the target, may have made it
        out.print(f"not judged: {rule} came only while the host stalled ({same[0].stall * 1e3:.0f} ms "
                  f"while waiting), on every try: {same[0].detail}", highlight=False, soft_wrap=True)
        return 0
    if site is not None:
        rule = f"{rule} at {site}"
    out.print(f"not reproduced: expected {rule}, got "
              f"{'; '.join(f'{p.rule}: {p.detail}' for p in problems) or 'no problem'}", highlight=False,
              soft_wrap=True)
    return 1 if any(p.rule == Rule.BABBLING for p in problems) else 0
