"""`record`, `replay` and `import`: MCAP captures of real traffic, and their replay against the
grammar (the capture code itself lives in the top-level `captures` package)."""
from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import click
from rich.console import Console

from tetra_conformance.captures.importers import FORMATS

from . import cli
from .cluster_opts import cluster_options, expand_captures, replay_on_cluster_for_cli, slice_option
from .common import (CliError, OutputPath, lifecycle_from, open_profile, profile_option, revision_option,
                     start_options)
from .recording import recorded


def _new_output(path, force):
    p = Path(path)
    if p.exists() and not force:
        raise CliError(f"{path} exists; give --force to overwrite it (nothing recorded is replaced "
                       f"silently)")
    if not p.parent.exists():
        raise CliError(f"{path}: directory {p.parent} does not exist")
    return p


def _host_port(text, what):
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise CliError(f"{what} {text!r}: expected HOST:PORT")
    return host, int(port)


def _discard(writer, path):
    """The recording never started: remove the empty file we created (we never overwrite one)."""
    writer.close()
    try:
        os.remove(path)
    except OSError:
        pass


def _remove(path):
    try:
        os.remove(path)
    except OSError:
        pass


class _Stop:
    """SIGINT/SIGTERM end the recording cleanly (a valid file is closed)."""

    def __init__(self, on_stop):
        self.on_stop = on_stop
        self.old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            self.old[s] = signal.signal(s, lambda *_: self.on_stop())
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)


@cli.command()
@click.argument("board", type=click.Choice(["power", "drive", "tcp"]))
@click.option("--target", "--device", "device",
              help="The device: power/drive its port (a device or pyserial URL; --device is the old "
                   "name), tcp the module's HOST:PORT.")
@click.option("--pty", "use_pty", is_flag=True, default=True,
              help="power/drive: give the host a new pseudo-terminal (the default and only host side).")
@click.option("--upstream", help="tcp: the module's HOST:PORT (the same as --target).")
@click.option("--listen", default="127.0.0.1:0", show_default=True, help="tcp: where clients connect.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The .mcap to write.")
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
@click.option("--decoded", is_flag=True,
              help="Also write a decoded JSON channel (/tetra/<link>/decoded) and the violations "
                   "replay would report (/tetra/<link>/violations), for Foxglove.")
@click.option("--live", "live", default=None, is_flag=False, flag_value="127.0.0.1:8765", metavar="[HOST:PORT]",
              help="Also serve every channel as it happens over the Foxglove WebSocket protocol "
                   "(default 127.0.0.1:8765); implies --decoded.")
@start_options
@profile_option
@revision_option
def record(board, device, use_pty, upstream, listen, output, force, decoded, live, target_cmd,
           start_timeout, profile_path, revision):
    """Record the traffic between host software and a board (or TCP module), forwarding it
    unchanged. Stops on Ctrl-C or SIGTERM and closes a valid file. With --target-cmd the board
    (or module) is a program started here, and stopped when the recording ends.

    Exit 0 recorded, 2 bad arguments, an output that exists or a target that cannot be opened."""
    profile = open_profile(profile_path)
    revision = revision or profile.revision_for(board)
    sup = None
    if target_cmd is not None:
        if device or upstream:
            raise CliError("give --target (or --upstream) or --target-cmd, not both")
        _new_output(output, force)   # (before the program is started, not after)
        sup = _start_target(board, lifecycle_from(None, (), target_cmd, None, start_timeout),
                            profile, revision)
        device = sup.address.text
    try:
        return _record(board, device, use_pty, upstream, listen, output, force, decoded, live,
                       profile, revision)
    finally:
        if sup is not None:
            if sup.exited():
                click.echo(f"the target program {sup.program.death().text}", err=True)
            sup.close()


def _start_target(board, life, profile, revision):
    """The --target-cmd program started (transport.supervisor), answering its probe."""
    from tetra_conformance.transport.supervisor import Probe, StartError
    sup = life.supervisor(board, Probe.for_board(board, revision, profile))
    try:
        sup.start()
    except StartError as exc:
        sup.close()
        raise CliError(f"--target-cmd: {exc}") from None
    return sup


def _record(board, device, use_pty, upstream, listen, output, force, decoded, live, profile, revision):
    from tetra_conformance.captures.recorder import RecorderError, SerialRecorder, TcpRecorder
    from tetra_conformance.captures.writer import CaptureWriter

    if board == "tcp":
        upstream = upstream or device  # --target names the device here too: the module
        if not upstream:
            raise CliError("record tcp needs --target HOST:PORT (the module; --upstream is the same)")
        up, lis = _host_port(upstream, "--upstream"), _host_port(listen, "--listen")
    elif not device:
        raise CliError(f"record {board} needs --target (a serial device or pyserial URL)")
    else:
        from .common import check_serial_target
        check_serial_target(device)
    live_at = _host_port(live, "--live") if live else None
    out = _new_output(output, force)
    writer = CaptureWriter(out, board=board, profile=profile.name, revision=revision,
                           source="tcp-proxy" if board == "tcp" else "pty-proxy")
    if live_at:
        from tetra_conformance.captures.live import LiveError, LiveServer, LiveWriter
        try:
            server = LiveServer(*live_at)
        except LiveError as exc:
            _discard(writer, out)
            raise CliError(str(exc)) from None
        if board != "tcp":
            server.advertise(board, ("host_to_board", "board_to_host"))
        writer = LiveWriter(writer, server)
        click.echo(f"live view: ws://{server.host}:{server.port} (Foxglove: open a connection, "
                   f"Foxglove WebSocket)", err=True)
        decoded = True
    if board == "tcp":
        import asyncio

        if decoded:  # each message decoded and judged as it passes, like the serial boards
            from tetra_conformance.captures.live import JudgingWriter, TcpLiveJudge
            from tetra_conformance.spec.tcp_module import tcp_grammar
            writer = JudgingWriter(writer, TcpLiveJudge(writer, tcp_grammar(revision), profile))
        rec = TcpRecorder(up, lis, writer)

        async def main():
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for s in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(s, stop.set)
            await rec.serve(lambda a: click.echo(f"listening on {a[0]}:{a[1]}", nl=True) or
                            sys.stdout.flush(), stop)
        try:
            asyncio.run(main())
        except OSError as exc:
            _discard(writer, out)
            raise CliError(f"--listen {listen}: {exc.strerror or exc}") from None
        counts = rec.counts
    else:
        dec = None
        if decoded:
            from tetra_conformance.captures.live import LiveJudge, fan_out
            from tetra_conformance.captures.recorder import DecodedChannel
            from tetra_conformance.spec import serial_grammar
            g = serial_grammar(revision, profile)
            dec = fan_out(DecodedChannel(writer, board, board, g),
                          LiveJudge(writer, board, board, g, profile.timeout_s(board)))
        try:
            rec = SerialRecorder(device, writer, board, dec,
                                 log=lambda msg: click.echo(f"warning: {msg}", err=True))
        except RecorderError as exc:
            if dec is not None:
                dec.close()
            _discard(writer, out)
            raise CliError(str(exc)) from None
        # The signal handlers first: a host that reads the port line may stop us at once.
        with _Stop(rec.stop.set):
            rec.start()
            click.echo(f"host port: {rec.path}")
            sys.stdout.flush()
            rec.run()
        if dec is not None:  # the decoded and judged frames still held go out before the file closes
            for t in rec._threads:
                t.join(1.0)
            dec.close()
        rec.close()
        if rec.error:
            click.echo(f"stopped: {rec.error}", err=True)
        counts = rec.counts
    click.echo(f"wrote {out}: " + ", ".join(f"{k} {v} bytes" for k, v in counts.items()), err=True)
    return 0


@cli.command()
@click.argument("files", nargs=-1, required=True, type=click.Path())
@click.option("--json", "json_path", type=OutputPath(), help="JSON report.")
@click.option("--junit", "junit_path", type=OutputPath(), help="JUnit XML report.")
@click.option("--html", "html_path", type=OutputPath(),
              help="Offline HTML page: violations on a timeline, response-time plots, every bad frame.")
@click.option("--show", default=20, show_default=True, help="Bad frames printed per file.")
@profile_option
@revision_option
@cluster_options
@slice_option
@recorded("replay")
def replay(files, json_path, junit_path, html_path, show, profile_path, revision, workers, scheduler,
           dashboard, slice_mb, rec):
    """Replay captures (files, folders of .mcap, globs) against the grammar and report every
    violation: one row per bad frame with every rule it broke.

    Exit 0 clean, 1 violations, 2 a file unreadable or cut short."""
    from tetra_conformance.captures.reader import CaptureError
    from tetra_conformance.captures.replay import replay_file
    from tetra_conformance.conformance import replay_report

    profile = open_profile(profile_path)
    out = Console()
    files = expand_captures(files)
    replay_one = (lambda path: replay_file(path, profile, revision, timing=bool(html_path))) \
        if not (workers or scheduler or dashboard) else \
        replay_on_cluster_for_cli(files, profile, revision, workers, scheduler, dashboard, bool(html_path),
                                  slice_mb)
    reports, worst = [], 0
    rec.begin({"target": str(files[0]) if len(files) == 1 else f"{len(files)} captures: {', '.join(map(str, files))}",
               "profile": profile.name,
               "revision": revision}, total=len(files))
    for i, path in enumerate(files):
        try:
            rep = replay_one(path)
        except CaptureError as exc:
            click.echo(f"error: {exc}", err=True)
            worst = 2
            reports.append({"file": path, "error": str(exc)})
            rec.replay_file(i, path, None, str(exc))
            continue
        reports.append(rep)
        rec.replay_file(i, path, rep)
        _print_report(out, rep, show)
        if rep.stopped is not None:
            worst = 2
        elif rep.violations:
            worst = max(worst, 1)
    total = replay_report.summary(reports)
    rec.replay_summary(total)
    if len(files) > 1:
        rules = ", ".join(f"{k} {v}" for k, v in total["violations_per_rule"].items()) or "none"
        out.print(f"[bold]all {total['files']} files[/]: {total['requests']} requests, "
                  f"{total['bad_frames']} bad frame(s), {total['violations']} violation(s) "
                  f"(per rule: {rules})" + (f", {total['unreadable']} unreadable" if total["unreadable"] else ""),
                  highlight=False)
    if json_path:
        data = [dict(r.to_json(), rows=replay_report.rows(r)) if hasattr(r, "to_json") else r
                for r in reports]
        Path(json_path).write_text(json.dumps({"tool": "tetra-conform replay", "summary": total,
                                               "files": data}, indent=1))
    if junit_path:
        _write_junit(junit_path, reports)
    if html_path:
        replay_report.write_html(html_path, reports, profile)
    return worst


def _print_report(out, rep, show):
    from tetra_conformance.conformance.frame_view import cut
    from tetra_conformance.conformance.replay_report import LEGEND, arrow, rows
    frames = sum(rep.frames.values())
    out.print(f"[bold]{rep.path}[/]: {rep.meta.get('board', '?')} at revision "
              f"{rep.meta.get('revision', '?')}, {frames} requests over {rep.span_s:.1f} s, "
              f"{len(rep.violations)} violation(s)", highlight=False)
    if rep.frames:
        out.print("  requests: " + ", ".join(f"{k} {v}" for k, v in sorted(rep.frames.items())),
                  highlight=False)
    if rep.violations:
        out.print("  per rule: " + ", ".join(f"{k} {v}" for k, v in sorted(rep.by_rule.items())),
                  highlight=False)
        from rich.table import Table
        bad = rows(rep)
        table = Table(show_lines=False, caption=LEGEND, caption_justify="left")
        for col in ("t (s)", "link", "rules", "frame / detail"):
            table.add_column(col, overflow="fold")
        for r in bad[:show]:
            around = "\n".join(f"[dim]{arrow(a['direction'])} {a['t']:.4f} {cut(a['hex'], 60)}[/]"
                               for a in r["around"])
            asked = f" (answer to {r['command']})" if r["request"] and r["command"] else ""
            table.add_row(f"{r['t']:.4f}", r["link"], "\n".join(r["rules"]),
                          f"{arrow(r['direction'])} {cut(r['frame'], 80)}{asked}\n" + "\n".join(r["details"]) +
                          (f"\n{around}" if around else ""))
        out.print(table)
        if len(bad) > show:
            out.print(f"  … and {len(bad) - show} more bad frames (see --json)")
    if rep.stopped is not None:
        out.print(f"  [red]read stopped at byte {rep.stopped.offset}: {rep.stopped.reason}[/]; "
                  f"the report covers what came before", highlight=False, soft_wrap=True)  # one line


def _write_junit(path, reports):
    import xml.etree.ElementTree as ET
    from tetra_conformance.captures.replay import RULES

    root = ET.Element("testsuites", name="tetra-conform replay")
    for rep in reports:
        if isinstance(rep, dict):
            suite = ET.SubElement(root, "testsuite", name=rep["file"], tests="1", failures="0",
                                  errors="1")
            case = ET.SubElement(suite, "testcase", name="readable", classname=rep["file"])
            ET.SubElement(case, "error", message=rep["error"])
            continue
        by_rule = {}
        for v in rep.violations:
            by_rule.setdefault(v.rule, []).append(v)
        failures = sum(1 for r in RULES if r in by_rule)
        suite = ET.SubElement(root, "testsuite", name=rep.path, tests=str(len(RULES) + 1),
                              failures=str(failures), errors=str(int(rep.stopped is not None)))
        case = ET.SubElement(suite, "testcase", name="readable", classname=rep.path)
        if rep.stopped is not None:
            ET.SubElement(case, "error", message=f"stopped at byte {rep.stopped.offset}: "
                                                 f"{rep.stopped.reason}")
        for rule, what in RULES.items():
            case = ET.SubElement(suite, "testcase", name=rule, classname=rep.path)
            if rule in by_rule:
                vs = by_rule[rule]
                f = ET.SubElement(case, "failure", message=f"{len(vs)} x {what}")
                f.text = "\n".join(f"t={v.t:.4f} {v.link} {v.hex}: {v.detail}" for v in vs[:50])
    from tetra_conformance.conformance.xml_out import write_xml
    write_xml(root, path)


IMPORT_OPTIONS = {"host_side": "--host-side", "fd": "--fd", "device": "--device",
                  "adapter": "--adapter", "endpoints": "--endpoints"}


def _import_help():
    return "\n".join(f"{name}: {f.what}." for name, f in FORMATS.items())


@cli.command(name="import", help=f"""Turn a log another tool made of a host talking to a board
into a capture (times kept), for replay. FORMAT is one of:

\b
{_import_help()}

Each says what it skipped and why. Exit 0 written, 2 a log it cannot read (the line or packet is
named; nothing is written), no traffic in it, or an output that exists (--force).""")
@click.argument("fmt", metavar="FORMAT", type=click.Choice(list(FORMATS)))
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The .mcap to write.")
@click.option("--board", required=True, type=click.Choice(["power", "drive"]))
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
@click.option("--host-side", "host_side", type=click.Choice(["left", "right"]),
              help="socat: the address the host is on; left (the first, the default) makes `>` host "
                   "to board.")
@click.option("--fd", type=click.IntRange(0, 2**31), help="strace: the port's descriptor (in every process).")
@click.option("--device", help="strace: the port's PATH (the descriptor opened on it); usb-pcap: the "
                               "adapter's BUS.ADDR (when several devices move bulk data).")
@click.option("--adapter", type=click.Choice(["ftdi", "cdc-acm", "raw"]),
              help="usb-pcap: the adapter's kind when the capture holds no device descriptor "
                   "(cdc-acm and raw: bulk data as it is; also CP210x, PL2303, CH34x).")
@click.option("--endpoints", metavar="IN,OUT",
              help="usb-pcap: the bulk endpoints of the port (like 0x83,0x04 for an FT2232's port B).")
@profile_option
@revision_option
def import_log(fmt, file, output, board, force, host_side, fd, device, adapter, endpoints,
               profile_path, revision):
    from tetra_conformance.captures.importers.common import LogError, Tally
    from tetra_conformance.captures.importers.write import NoTraffic, write_capture

    spec = FORMATS[fmt]
    given = {"host_side": host_side, "fd": fd, "device": device, "adapter": adapter,
             "endpoints": endpoints}
    for key, value in given.items():
        if value is not None and key not in spec.options:
            raise CliError(f"{IMPORT_OPTIONS[key]} is not an option of import {fmt}")
    profile = open_profile(profile_path)
    if Path(output).resolve() == Path(file).resolve():
        raise CliError(f"{output}: that is the log being imported; give another -o (the log "
                       f"would be replaced)")
    out = _new_output(output, force)
    tally = Tally()
    options = {k: v for k, v in given.items() if k in spec.options and v is not None}
    try:
        done = write_capture(spec.reader()(file, tally, name=file, **options), out, board=board,
                             profile=profile.name, revision=revision or profile.revision_for(board),
                             source=f"{fmt} {os.path.basename(file)}")
    except NoTraffic:
        raise CliError(f"{file}: {spec.hint}" + (f" (skipped: {tally.skipped_text()})"
                                                   if tally.skipped else "")) from None
    except LogError as exc:
        raise CliError(str(exc)) from None
    sizes = ", ".join(f"{d} {n} bytes" for d, n in sorted(done.bytes.items(), reverse=True))
    click.echo(f"wrote {out}: {done.pieces} {spec.unit} ({sizes}) over {done.span_s:.3f} s" +
               (f"; skipped {tally.skipped_text()}" if tally.skipped else ""))
    for text in tally.notes:
        click.echo(f"note: {text}")
    return 0
