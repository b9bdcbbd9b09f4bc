"""`clientcheck`: run an integrator's program against a reference board and report every frame
it got wrong."""
from __future__ import annotations

import json
import subprocess

import click

from . import cli
from .common import CliError, OutputPath, open_profile, profile_option
from .serve import fault_option


@cli.command(context_settings={"ignore_unknown_options": True})
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]))
@click.option("--report", "report_path", type=OutputPath(), help="JSON report of violations.")
@click.option("--timeout", default=300.0, show_default=True, help="Seconds the client may run.")
@fault_option
@profile_option
@click.argument("command", nargs=-1, required=True, type=click.UNPROCESSED)
def clientcheck(board, report_path, timeout, faults, profile_path, command):
    """Start a reference BOARD, run COMMAND with {port} replaced by its pty path (or HOST:PORT),
    and report every frame the client sent that breaks the protocol. Exit 1 on a MUST rule."""
    from tetra_conformance.conformance.clientcheck import ClientChecker, TcpClientChecker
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
        checker = ClientChecker(board, serial_grammar(profile.revision, profile))
        server = start_pty_board(board, profile=profile, faults=faults, observer=checker.observe)
        if server.watch_unread():  # a pty shows answer bytes the client left unread
            checker.rules.unread_probe = server.unread_by_host
        stop = server.shutdown
        where = server.path
    argv = [a.replace("{port}", where) for a in command]
    try:
        proc = subprocess.run(argv, timeout=timeout)
    except FileNotFoundError:
        stop()
        raise CliError(f"cannot run {argv[0]!r}: no such program") from None
    except subprocess.TimeoutExpired:
        stop()
        raise CliError(f"the client ran longer than {timeout:g} s") from None
    stop()
    checker.finish(report_path)
    for v in checker.violations:
        click.echo(f"{v.time:9.3f}s  {v.rule:22} {v.frame}  {v.detail}")
    for note in checker.notes():
        click.echo(f"note: {note}")
    click.echo(f"client exited {proc.returncode}; {checker.frames} frame(s), "
               f"{len(checker.violations)} violation(s)")
    return 1 if checker.failed() else 0
