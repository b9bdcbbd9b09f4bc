"""`clientcheck`: run an integrator's program against a reference board and report every frame
it got wrong."""
from __future__ import annotations

import subprocess

import click

from . import cli
from .common import CliError, OutputPath, open_profile, profile_option
from .recording import recorded
from .serve import fault_option


@cli.command(context_settings={"ignore_unknown_options": True})
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]))
@click.option("--report", "--json", "report_path", type=OutputPath(), help="JSON report of violations.")
@click.option("--junit", "junit_path", type=OutputPath(), help="JUnit XML report (one case per rule).")
@click.option("--timeout", default=300.0, show_default=True,
              help="Seconds the client may run; a client still running then is stopped and fails.")
@fault_option
@profile_option
@click.argument("command", nargs=-1, required=True, type=click.UNPROCESSED)
@recorded("clientcheck")
def clientcheck(board, report_path, junit_path, timeout, faults, profile_path, command, rec):
    """Start a reference BOARD, run COMMAND with {port} replaced by its pty path (or HOST:PORT),
    and report every frame the client sent that breaks the protocol.

    Exit 0 the client exited 0, sent frames and broke no rule; 1 a rule was broken, or the
    client exited non-zero, sent no frame or ran past --timeout; 2 bad arguments or a client
    that cannot be started."""
    from tetra_conformance.conformance.clientcheck import (ClientChecker, TcpClientChecker,
                                                           client_failures)
    profile = open_profile(profile_path)
    if board == "tcp":
        from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
        server, (host, port), stop = start_tcp_thread(faults=faults, quiet=True)
        checker = TcpClientChecker(server.robot.grammar)
        server.observer = checker.observe
        where = f"{host}:{port}"
    else:
        from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
        from tetra_conformance.spec import serial_grammar
        checker = ClientChecker(board, serial_grammar(profile.revision, profile), link_name="this pty")
        server = start_pty_board(board, profile=profile, faults=faults, observer=checker.observe,
                                 watch_link=True)  # a pty shows what the client left unread
        stop = server.shutdown
        where = server.path
    argv = [a.replace("{port}", where) for a in command]
    rec.begin({"board": board, "target": " ".join(command)[:500], "profile": profile.name,
               "revision": profile.revision, "faults": list(faults)}, total=1)
    client = {"argv": argv, "exit": None, "timed_out": False, "timeout": timeout}
    try:
        proc = subprocess.Popen(argv)
    except (FileNotFoundError, PermissionError) as exc:
        stop()
        raise CliError(f"cannot run {argv[0]!r}: {exc.strerror or exc}") from None
    try:
        client["exit"] = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        client["timed_out"] = True
        proc.kill()
        client["exit"] = proc.wait()
    except BaseException:  # Ctrl-C, SIGTERM (cli.Terminated): the client goes with us
        proc.kill()
        proc.wait()
        raise
    finally:
        stop()
    checker.finish(report_path, client)
    failures = client_failures(checker, client)
    rec.clientcheck_result(checker, client, failures)
    echo_findings(checker)
    if junit_path:
        _write_junit(junit_path, board, checker, failures)
    click.echo(verdict_line(checker, client, failures))
    return 1 if failures or checker.failed() else 0


def echo_findings(checker, err=False):
    """Each violation with its fix, then what was not checked."""
    for v in checker.violations:
        click.echo(f"{v.time:9.3f}s  {v.level:4} {v.rule:22} {v.frame}  {v.detail}", err=err)
        if v.fix:
            click.echo(f"{'':11}  fix: {v.fix}", err=err)
    for note in checker.notes():
        click.echo(f"note: {note}", err=err)


def verdict_line(checker, client, failures) -> str:
    """The last line: what failed first (the client's own run, then its frames), so `FAIL` is
    never followed by something that reads as a pass: a client process that exited 0 while
    its frames broke rules is said apart from the failure, as a fact about the process."""
    counts = f"{len(checker.violations)} violation(s) in {checker.frames} frame(s)"
    by_rule = {}
    for v in checker.violations:
        by_rule[v.rule] = by_rule.get(v.rule, 0) + 1
    broke = ", ".join(f"{r} x{n}" for r, n in by_rule.items())
    if failures:
        return f"FAIL: {'; '.join(d for _, d in failures)}; {counts}" + (f": {broke}" if broke else "")
    if by_rule:
        exited = (f"; the client process itself exited {client['exit']}, which does not "
                  f"make its frames right") if client else ""
        return f"FAIL: the client's frames broke {len(by_rule)} rule(s): {broke} ({counts}){exited}"
    return f"ok: {counts}; the client exited {client['exit']}" if client else f"ok: {counts}"


def _write_junit(path, board, checker, failures):
    """One test case per rule (the client's own run is one more), failed where it was broken."""
    import xml.etree.ElementTree as ET
    from tetra_conformance.conformance.clientcheck import RULE_HELP

    by_rule = {}
    for v in checker.violations:
        by_rule.setdefault(v.rule, []).append(v)
    client = dict(failures)
    rules = [r for r in RULE_HELP if r not in ("client-exit", "no-frame", "client-timeout")]
    rules += [r for r in by_rule if r not in rules]
    failed = sum(1 for r in rules if r in by_rule) + bool(client)
    root = ET.Element("testsuites")
    suite = ET.SubElement(root, "testsuite", name=f"tetra-conform clientcheck {board}",
                          tests=str(len(rules) + 1), failures=str(failed))
    case = ET.SubElement(suite, "testcase", classname=f"clientcheck.{board}", name="client run")
    if client:
        ET.SubElement(case, "failure", message="; ".join(client.values())).text = "\n".join(
            f"{r}: {d}" for r, d in client.items())
    for rule in rules:
        case = ET.SubElement(suite, "testcase", classname=f"clientcheck.{board}", name=rule)
        if rule in by_rule:
            vs = by_rule[rule]
            f = ET.SubElement(case, "failure", message=f"{len(vs)} x {rule}: {vs[0].detail}")
            f.text = "\n".join(f"t={v.time:.3f} {v.frame}: {v.detail}" for v in vs[:50]) + \
                (f"\nfix: {vs[0].fix}" if vs[0].fix else "")
    from tetra_conformance.conformance.xml_out import write_xml
    write_xml(root, path)
