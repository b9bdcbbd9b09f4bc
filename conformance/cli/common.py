"""What every subcommand shares: the error type that becomes an exit code, option helpers."""
from __future__ import annotations

import click

from tetra_conformance.spec import GrammarError, ProfileError, load_profile
from tetra_conformance.spec.tcp_module import TcpError


class CliError(Exception):
    """A problem the user can fix; printed as `error: ...` with exit code `code`."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


class OutputPath(click.Path):
    """A file we will write after a long run: its folder must exist now, not after the run."""

    def __init__(self):
        super().__init__(dir_okay=False, writable=True)

    def convert(self, value, param, ctx):
        import os
        value = super().convert(value, param, ctx)
        folder = os.path.dirname(os.path.abspath(value))
        if not os.path.isdir(folder):
            self.fail(f"{value}: the folder {folder} does not exist", param, ctx)
        return value


class HtmlDir(click.Path):
    """A folder to write (made if missing) or NAME.html; its parent must exist now."""

    def __init__(self):
        super().__init__(file_okay=True, dir_okay=True, writable=True)

    def convert(self, value, param, ctx):
        value = super().convert(value, param, ctx)
        from pathlib import Path
        parent = Path(value).absolute().parent
        if not parent.is_dir():
            self.fail(f"{value}: the folder {parent} does not exist", param, ctx)
        return value


def profile_option(f):
    return click.option("--profile", "profile_path", type=click.Path(dir_okay=False),
                        metavar="NAME|FILE",
                        help="Device profile: a built-in name (default, manual, vendor-host; "
                             "`tetra-conform profiles` lists them) or a TOML file laid over one.")(f)


def revision_option(f):
    return click.option("--revision", default=None,
                        help="Protocol revision (default: the profile's; the default profile speaks the "
                             "newest, `--profile manual` pins 'manual').")(f)


def lifecycle_options(f, restart=True):
    """--target-cmd, --restart-cmd, --start-timeout, --restart-wait (transport.supervisor)."""
    opts = [
        click.option("--target-cmd", default=None, metavar="'CMD ... {port}'",
                     help="Start the target yourself: a host build, simulator or emulator. {port} "
                          "becomes a free port on 127.0.0.1 (serial: served as socket://); "
                          "without it, the program's first line of output is its address (pty "
                          "path, HOST:PORT or pyserial URL). Run without a shell."),
        click.option("--start-timeout", type=click.FloatRange(0, min_open=True), default=10.0,
                     show_default=True, help="Seconds a started target has to answer its probe."),
    ]
    if restart:
        opts += [
            click.option("--restart-cmd", default=None, metavar="'CMD'",
                         help="Restart a target the harness does not start, e.g. "
                              "'labgrid-client -p PLACE power cycle' or a relay; then wait for it."),
            click.option("--restart-wait", type=click.FloatRange(0, min_open=True), default=10.0,
                         show_default=True,
                         help="Seconds a restarted target (or one resetting by itself) has to answer."),
        ]
    for o in reversed(opts):
        f = o(f)
    return f


def start_options(f):
    """--target-cmd and --start-timeout only: for commands that never restart a target."""
    return lifecycle_options(f, restart=False)


def lifecycle_from(target, faults=(), target_cmd=None, restart_cmd=None, start_timeout=10.0,
                   restart_wait=10.0):
    """The options as one transport.supervisor.Lifecycle, checked against --target and --fault."""
    from tetra_conformance.transport.supervisor import Lifecycle
    if target_cmd is not None:
        if target not in (None, "reference"):
            raise CliError(f"--target {target} and --target-cmd: give one (--target-cmd starts "
                           f"the target, --target names one that runs)")
        if faults:
            raise CliError("--fault applies to the reference target only, not to --target-cmd")
        if restart_cmd is not None:
            raise CliError("--restart-cmd restarts a target the harness does not start; with "
                           "--target-cmd the harness starts the program again itself")
        if not target_cmd.strip():
            raise CliError("--target-cmd is empty")
    if restart_cmd is not None and target in (None, "reference", "model"):
        raise CliError("--restart-cmd is for a target someone else serves (--target DEVICE or "
                       "HOST:PORT); our reference is restarted by the harness")
    return Lifecycle(target_cmd, restart_cmd, start_timeout, restart_wait)


def open_profile(path):
    try:
        return load_profile(path)
    except ProfileError as exc:
        raise CliError(str(exc)) from None


def check_serial_target(target, option="--target"):
    """A serial board given as HOST:PORT would be opened as a file: say what to write instead."""
    import os
    import re
    if target in (None, "reference", "model") or "://" in target or os.path.exists(target):
        return
    if re.fullmatch(r"(\[[0-9a-fA-F:]+\]|[\w.-]+):\d{1,5}", target):
        raise CliError(f"{option} {target}: a serial board is not reached at HOST:PORT; give "
                       f"socket://{target} (a raw TCP serial bridge) or rfc2217://{target}")


def parse_hex(tokens) -> bytes:
    """'02 43 47 03 07', '0243470307', '0x02,0x43', '[02] 43' all read as the same bytes."""
    text = " ".join(tokens)
    cleaned = text.replace(",", " ").replace("[", " ").replace("]", " ")
    out = bytearray()
    for i, tok in enumerate(cleaned.split()):
        t = tok[2:] if tok.lower().startswith("0x") else tok
        bad = next((ch for ch in t if ch not in "0123456789abcdefABCDEF"), None)
        if bad is not None:
            raise CliError(f"hex token {i + 1} {tok!r}: {bad!r} is not a hex digit")
        if len(t) % 2 or not t:
            raise CliError(f"hex token {i + 1} {tok!r}: {len(t)} hex digits, an odd number "
                           f"(a byte is two: is one missing?)" if t else
                           f"hex token {i + 1} {tok!r}: no hex digits")
        out += bytes.fromhex(t)
    if not out:
        raise CliError("no bytes given")
    return bytes(out)


def grammar_errors(fn):
    """Turn grammar/profile errors inside a command into CliError (exit 2)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*a, **kw):
        try:
            return fn(*a, **kw)
        except (GrammarError, ProfileError, TcpError) as exc:
            raise CliError(str(exc)) from None
    return wrapper
