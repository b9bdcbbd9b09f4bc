"""`serve` and `faults`: the reference boards and TCP module for integrators' own software.

While a board serves, lines on its standard input trigger events without a restart:
`estop on`, `estop off`, `bumper 3 on`, `charging 3`, `in 0x05` (power), `error left 7` (drive).
"""
from __future__ import annotations

import json
import signal
import sys
import threading
import time

import click

from . import cli
from .common import CliError, OutputPath, open_profile, profile_option, revision_option
from tetra_conformance.conformance.reference_impl.faults import FAULTS, FaultError, check_faults


def fault_option(f):
    return click.option("--fault", "faults", multiple=True, metavar="NAME",
                        help="Misbehave on purpose (repeatable); `tetra-conform faults` lists them.")(f)


@cli.command()
@click.option("--json", "as_json", is_flag=True, help="A JSON list of {name, boards, description}.")
def faults(as_json):
    """List every fault of every board and of the TCP server. Exit 0."""
    if as_json:
        click.echo(json.dumps([{"name": f.name, "boards": list(f.boards), "description": f.description}
                               for f in FAULTS], indent=1))
        return 0
    for f in FAULTS:
        click.echo(f"{f.name:22} {','.join(f.boards):17} {f.description}")
    return 0


def _stop_on_sigterm(stop):
    signal.signal(signal.SIGTERM, lambda *_: stop())


def _read_events(server, out, stop_at_eof=False):
    """Event lines from stdin, one per line; EOF ends the reading (and, with stop_at_eof, the
    server: the process that started it, holding the pipe's other end, is gone)."""
    def loop():
        for line in sys.stdin:
            words = line.split()
            if words:
                server.post_event(words[0], *words[1:])
        if stop_at_eof:
            server.shutdown()
    if sys.stdin is not None and not sys.stdin.closed:
        threading.Thread(target=loop, daemon=True).start()


@cli.command()
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]))
@click.option("--pty", "use_pty", is_flag=True, help="Serve on a new pseudo-terminal (the default).")
@click.option("--target", "--port", "port", default=None,
              help="Serial: a device or pyserial URL to serve on. TCP: the port (default 5100). "
                   "--port is the old name.")
@click.option("--host", default="127.0.0.1", show_default=True, help="TCP: address to bind.")
@click.option("--state", "state_dir", type=click.Path(file_okay=False),
              help="Directory for persistent state (parameters, maps, locations).")
@click.option("--line-rate", is_flag=True, help="Pace output at 115200 baud 8N1 byte time.")
@click.option("--strict", is_flag=True, help="Check the client: report every frame it got wrong.")
@click.option("--report", "report_path", type=OutputPath(),
              help="With --strict: write the client report (JSON) here on exit.")
@click.option("--until-stdin-closes", "stop_at_eof", is_flag=True, hidden=True,
              help="Stop when standard input ends (a parent that started this board has gone).")
@fault_option
@profile_option
@revision_option
def serve(board, use_pty, port, host, state_dir, line_rate, strict, report_path, stop_at_eof,
          faults, profile_path, revision):
    """Serve a reference board on a pty (prints its path first) or the TCP module.

    Exit 0 stopped (Ctrl-C, SIGTERM), 1 with --strict: the client broke a rule, 2 bad arguments
    or a port that cannot be opened."""
    profile = open_profile(profile_path)
    try:
        check_faults(faults, board)
    except FaultError as exc:
        raise CliError(str(exc)) from None
    if board == "tcp":
        from tetra_conformance.conformance.reference_impl.tcp_server import run_tcp_server
        try:
            tcp_port = int(port) if port else 5100
        except ValueError:
            raise CliError(f"--port {port!r}: a TCP port is a number") from None
        from tetra_conformance.conformance.clientcheck import TcpClientChecker
        made = []

        def make_checker(grammar):
            made.append(TcpClientChecker(grammar))
            return made[-1]
        rc = run_tcp_server(host, tcp_port, profile=profile, revision=revision,
                            state_dir=state_dir, faults=faults,
                            make_checker=make_checker if strict else None, report_path=report_path)
        for checker in made:
            _strict_summary(checker, report_path)
        return rc
    from tetra_conformance.conformance.reference_impl.serial_server import SerialServer, make_board
    try:
        model = make_board(board, profile=profile, faults=faults, state_dir=state_dir,
                           revision=revision, now=time.monotonic())
    except RuntimeError as exc:
        raise CliError(str(exc)) from None
    checker = None
    if strict:
        from tetra_conformance.conformance.clientcheck import ClientChecker
        checker = ClientChecker(board, model.grammar,
                                link_name=f"{port} (the board's end of a serial line)" if port else "this pty")
    server = SerialServer(model, line_rate=line_rate,
                          observer=checker.observe if checker else None)
    _stop_on_sigterm(server.shutdown)
    report = lambda msg: click.echo(f"event: {msg}", err=True)  # noqa: E731
    try:
        if port:
            click.echo(f"serving {board} board on {port}", err=True)
            _read_events(server, report, stop_at_eof)
            if checker:
                server.watch_link()
            server.serve_port(port, report)
        else:
            path = server.open_pty()
            if checker:
                server.watch_link()  # a pty shows what the client left unread
            click.echo(path)
            sys.stdout.flush()
            _read_events(server, report, stop_at_eof)
            server.serve_pty(report)
    except KeyboardInterrupt:
        pass
    except (OSError, ValueError) as exc:
        raise CliError(f"cannot serve on {port or 'a pty'}: {exc}") from None
    finally:
        if checker:
            checker.finish(report_path)
            _strict_summary(checker, report_path)
    if checker and checker.failed():
        return 1
    return 0


def _strict_summary(checker, report_path=None):
    """What --strict found, on stderr when the board stops (stdout carries the port): each
    violation, what was not checked, and one line saying why it exits 1 (or that it is ok)."""
    from .clientcheck import echo_findings, verdict_line
    echo_findings(checker, err=True)
    where = ""
    if checker.failed():
        where = f"; every frame in {report_path}" if report_path else "; --report FILE keeps every frame"
    click.echo(verdict_line(checker, None, []) + where, err=True)
