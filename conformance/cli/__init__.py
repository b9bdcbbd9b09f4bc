"""`tetra-conform`: one command fronting the grammar, the reference boards, the suite, the
fuzzer and capture replay. Each subcommand lives in a module of its own beside this one.

Exit codes everywhere: 0 good, 1 the thing checked has violations, 2 bad input, bad usage or an
unreachable target. No traceback reaches the user: errors are caught here and printed as one line.
"""
from __future__ import annotations

import re
import sys

import click

from .common import CliError

EXIT_USAGE = 2


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt: every `finally` and `with` on the way
    out runs, so a reference board this process started ends with it and its state folder goes
    (the default SIGTERM ends Python at once and left both behind)."""


def _terminate(signum, frame):
    raise Terminated()


def summary_line(cmd) -> str:
    """A command's first sentence, whole (click's own short help cuts it with '...')."""
    if cmd.short_help:
        return cmd.short_help
    text = " ".join((cmd.help or "").split("\n\n")[0].split())
    m = re.search(r"\.\s+(?=[A-Z])", text)
    return text[:m.start() + 1] if m else text


class Group(click.Group):
    """Imports a subcommand's module only when that command runs (or help lists them all):
    a command pays for its own imports only."""

    def get_command(self, ctx, name):
        if name not in self.commands:
            _register(_HOME.get(name))
        return super().get_command(ctx, name)

    def list_commands(self, ctx):
        _register()
        return super().list_commands(ctx)

    def format_commands(self, ctx, formatter):
        rows = [(name, summary_line(cmd)) for name, cmd in
                ((n, self.get_command(ctx, n)) for n in self.list_commands(ctx))
                if cmd is not None and not cmd.hidden]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=Group, context_settings={"help_option_names": ["-h", "--help"]},
             epilog="Exit codes everywhere: 0 good, 1 violations or failures found, 2 bad input, "
                    "bad usage or an unreachable target, 3 an internal error (a bug).")
@click.version_option(package_name="tetra-conformance")
def cli():
    """Conformance and fuzz testing for the TETRA-DS V control protocol."""


_MODULES = ("decode", "spec_cmd", "serve", "check", "faults", "fuzz", "captures", "clientcheck",
            "profiles", "profile_cmd", "report", "export_cmd", "runs")
# The module each command is defined in; a command not named here makes every module load.
_HOME = {"decode": "decode", "encode": "decode", "spec": "spec_cmd", "serve": "serve",
         "faults": "serve", "check": "check", "fuzz": "fuzz", "record": "captures",
         "replay": "captures", "import": "captures", "clientcheck": "clientcheck",
         "profiles": "profiles", "profile": "profile_cmd", "report": "report", "coverage": "report",
         "export": "export_cmd", "runs": "runs", "web": "runs"}


def _register(only: str | None = None):
    """Import the modules that add their commands to `cli` (each does, on import): `only`
    that one, else all."""
    for name in (only,) if only else _MODULES:
        try:
            __import__(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise


def _refusals():
    from tetra_conformance.spec import GrammarError, ProfileError
    from tetra_conformance.spec.tcp_module import TcpError
    return GrammarError, ProfileError, TcpError


def main(argv=None):
    try:
        rv = cli.main(args=argv, prog_name="tetra-conform", standalone_mode=False)
        return rv if isinstance(rv, int) else 0
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.UsageError as exc:  # one error style: `error: ...`, after the usage line
        if exc.ctx is not None:
            click.echo(exc.ctx.get_usage(), err=True)
            click.echo(f"Try '{exc.ctx.command_path} --help' for help.", err=True)
        click.echo(f"error: {exc.format_message()}", err=True)
        return EXIT_USAGE
    except click.ClickException as exc:
        click.echo(f"error: {exc.format_message()}", err=True)
        return EXIT_USAGE
    except click.exceptions.Abort as exc:  # click turns Ctrl-C (and our SIGTERM) into Abort
        if isinstance(exc.__cause__, Terminated):
            click.echo("terminated", err=True)
            return 143
        click.echo("aborted", err=True)
        return 130
    except CliError as exc:
        click.echo(f"error: {exc}", err=True)
        return exc.code
    except _refusals() as exc:  # the grammar or a profile refuses what was given (--revision bogus)
        click.echo(f"error: {exc}", err=True)
        return EXIT_USAGE
    except Terminated:
        click.echo("terminated", err=True)
        return 143
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as exc:
        if getattr(exc, "filename", None):  # a path the user gave (a report, an output file)
            click.echo(f"error: {exc.filename}: {exc.strerror or exc}", err=True)
            return EXIT_USAGE
        click.echo(f"internal error (a bug in tetra-conformance, please report it): "
                   f"{type(exc).__name__}: {exc}", err=True)
        return 3
    except Exception as exc:  # never a traceback for the user; say it is ours
        click.echo(f"internal error (a bug in tetra-conformance, please report it): "
                   f"{type(exc).__name__}: {exc}", err=True)
        return 3


def run():  # console entry point
    import signal
    signal.signal(signal.SIGTERM, _terminate)
    sys.exit(main())
