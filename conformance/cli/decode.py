"""`decode` and `encode`: one frame (or a raw stream) through the grammar, and back."""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import click
from rich.console import Console

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar
from tetra_conformance.spec.framing import STX_B
from tetra_conformance.spec.rules import Rule
from tetra_conformance.spec.tcp_module import END_MARKER, tcp_grammar

from . import cli
from .common import CliError, grammar_errors, open_profile, parse_hex, profile_option, revision_option

BOARD_CHOICE = click.Choice(["power", "drive", "tcp"])


def _grammar(revision, profile_path):
    profile = open_profile(profile_path)
    return serial_grammar(revision or profile.revision, profile)


def _tcp_grammar(revision, profile_path):
    from tetra_conformance.spec.tcp_module import END_MARKER, tcp_grammar
    profile = open_profile(profile_path)
    return tcp_grammar(revision or profile.revision_for("tcp"))


@cli.command()
@click.argument("hex_tokens", nargs=-1, metavar="HEX...")
@click.option("--board", type=BOARD_CHOICE, help="Board the frame belongs to (default: any serial).")
@click.option("--answer-to", "answer_to", metavar="CMD",
              help="The request this response answers (binary replies carry no command).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object per frame.")
@click.option("--stream", "stream_file", type=click.Path(dir_okay=False),
              help="Decode a raw byte stream from FILE instead of HEX.")
@click.option("--summary", is_flag=True, help="With --stream: counts per command and per error.")
@profile_option
@revision_option
@grammar_errors
def decode(hex_tokens, board, answer_to, as_json, stream_file, summary, profile_path, revision):
    """Decode a frame given as hex (one string or byte tokens: 02 43 47 03 07).

    Exit 0 for a valid frame, 1 for a frame with violations, 2 for input that is not a frame.
    """
    if board == "tcp":
        return _decode_tcp(hex_tokens, stream_file, as_json, revision, profile_path)
    g = _grammar(revision, profile_path)
    if stream_file:
        if hex_tokens:
            raise CliError("give either HEX or --stream FILE, not both")
        return _decode_stream(g, Path(stream_file), board, as_json, summary)
    if not hex_tokens:
        raise CliError("nothing to decode: give HEX bytes or --stream FILE")
    raw = parse_hex(hex_tokens)
    events = StreamDecoder("any", max_frame_len=max(64, len(raw))).feed(raw)
    frames = [e for e in events if not isinstance(e, FramingError)]
    errors = [e for e in events if isinstance(e, FramingError)]
    if not frames and raw[:1] == STX_B and len(raw) >= 4:
        # Not cuttable as a stream (e.g. NUM disagrees with the length): judge it as one frame,
        # so the errors say which byte is wrong.
        frames, errors = [_WholeFrame(raw)], []
    if not frames:
        reasons = "; ".join(str(e) for e in errors) or "incomplete frame"
        raise CliError(f"not a frame: {reasons}")
    worst = 0
    console = Console()
    for fr in frames:
        d = g.decode(fr.raw, board, answer_to)
        worst = max(worst, 0 if d.ok else 1)
        if as_json:
            click.echo(json.dumps(d.to_json()))
        else:
            _print_decoded(console, d)
    for e in errors:
        click.echo(f"framing: {e}", err=True)
        worst = 2
    return _exit(worst)


class _WholeFrame:
    def __init__(self, raw):
        self.raw = raw


def _exit(code):
    if code:
        raise click.exceptions.Exit(code)
    return 0


def _print_decoded(console, d):
    head = d.command or ("reply" if d.kind != "request" else "?")
    flag = f" flag 0x{d.flag:02X}" if d.flag is not None else ""
    console.print(f"[bold]{head}[/] {d.kind}{flag}  LRC {'ok' if d.lrc_ok else '[red]BAD[/]'}  "
                  f"[dim]{d.raw.hex(' ')}[/]", highlight=False)
    if d.fields:
        for k, v in d.fields.items():
            console.print(f"  {k} = {v}", highlight=False)
    elif d.values:
        console.print(f"  values {list(d.values)}", highlight=False)
    elif d.kind == "ascii" and d.payload:
        console.print(f"  payload {d.payload!r}", highlight=False)
    for e in d.errors:
        console.print(f"  [red]error:[/] {e}", highlight=False)


def _decode_stream(g, path, board, as_json, summary):
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise CliError(f"{path}: {exc.strerror}") from None
    dec = StreamDecoder("any")
    # A summary needs no frame of its own: runs of clean requests are judged at once (numpy,
    # spec/bulk.py), the rest frame by frame exactly as before
    runs = None
    if summary:
        from tetra_conformance.spec.bulk import CleanRun, RequestRuns
        runs = RequestRuns(g, board, dec)
    per_command, per_error = Counter(), Counter()
    worst = 0
    console = Console()
    with fh:
        while True:
            chunk = fh.read(1 << 16)
            if runs is None:
                events = dec.feed(chunk) if chunk else dec.flush()
            else:
                events = runs.feed(chunk) if chunk else runs.finish()
            for e in events:
                if e.__class__ is FramingError:
                    per_error[str(e.rule)] += 1  # by rule id, as replay and the judge name it
                    worst = max(worst, 1)
                    if not summary:
                        click.echo(json.dumps({"framing_error": e.reason, "offset": e.offset,
                                               "hex": e.raw.hex(" ")}) if as_json
                                   else f"{path}: {e}")
                    continue
                if runs is not None and e.__class__ is CleanRun:
                    for code, n in e.counts:
                        per_command[code] += n
                    continue
                d = g.decode(e.raw, board)
                per_command[d.command or d.kind] += 1
                if d.errors:
                    worst = max(worst, 1)
                    for err in d.errors:
                        per_error[str(getattr(err, "rule", None) or Rule.MALFORMED)] += 1
                if not summary:
                    if as_json:
                        click.echo(json.dumps({"offset": e.offset, **d.to_json()}))
                    else:
                        console.print(f"@{e.offset}", end=" ")
                        _print_decoded(console, d)
            if not chunk:
                break
    if summary:
        out = {"frames": dict(per_command), "errors": dict(per_error)}
        if as_json:
            click.echo(json.dumps(out))
        else:
            console.print(f"{sum(per_command.values())} frame(s), {sum(per_error.values())} error(s)")
            for k, v in per_command.most_common():
                console.print(f"  {k:8} {v}")
            for k, v in per_error.most_common():
                console.print(f"  [red]{k}[/] {v}", highlight=False)
    return _exit(worst)


TCP_MESSAGE_LIMIT = 1 << 16  # bytes of a --stream without ',XX' before they are given up on


def _tcp_stream(path):
    """The messages of a TCP byte stream, read in pieces (a big file is never loaded whole, and
    each ',XX' is found once: no copy of the rest per message)."""
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise CliError(f"{path}: {exc.strerror}") from None
    buf, offset = b"", 0
    with fh:
        while True:
            chunk = fh.read(1 << 16)
            buf += chunk
            start = 0
            while True:
                end = buf.find(END_MARKER, start)
                if end < 0:
                    break
                yield offset + start, buf[start:end + len(END_MARKER)].strip(b" \r\n\t")
                start = end + len(END_MARKER)
            offset, buf = offset + start, buf[start:]
            if len(buf) > TCP_MESSAGE_LIMIT:
                raise CliError(f"{path}: byte {offset}: no ',XX' in the {len(buf)} bytes from "
                               f"there (not a TCP message stream?)")
            if not chunk:
                return


def _decode_tcp(tokens, stream_file, as_json, revision, profile_path):
    g = _tcp_grammar(revision, profile_path)
    if stream_file:
        if tokens:
            raise CliError("give either the TCP text or --stream FILE, not both")
        msgs = (m for _, m in _tcp_stream(stream_file))
        what = stream_file
    else:
        if not tokens:
            example = tcp_grammar().encode_request("STATUS").decode()
            raise CliError(f"nothing to decode: give the TCP text, e.g. {example}")
        # an argument's undecodable bytes come as surrogates (PEP 383): give back those bytes
        text = " ".join(tokens).encode("utf-8", "surrogateescape")
        msgs = g.split(text)
        what = repr(text[:40])
    worst, seen = 0, 0
    for m in msgs:
        seen += 1
        d = g.decode(m)
        worst = max(worst, 0 if d.ok else (2 if d.kind == "invalid" else 1))
        if as_json:
            click.echo(json.dumps(d.to_json()))
        else:
            click.echo(f"{d.command or '?'} {d.kind} {d.fields or list(d.values)}")
            for e in d.errors:
                click.echo(f"  error: {e}")
    if not seen:
        raise CliError(f"not a TCP message: no DS ... XX in {what}")
    return _exit(worst)


@cli.command(context_settings={"ignore_unknown_options": True})
@click.option("--board", type=BOARD_CHOICE, default=None, help="Board of the command.")
@click.argument("code")
@click.argument("values", nargs=-1, type=click.UNPROCESSED)
@profile_option
@revision_option
@grammar_errors
def encode(board, code, values, profile_path, revision):
    """Build a request frame and print it as hex: encode --board drive BE 320 320.

    Exit 0, 2 an unknown command or values that do not fit it."""
    if board == "tcp":
        g = _tcp_grammar(revision, profile_path)
        for i, v in enumerate(values):  # a TCP field is printable ASCII; a comma would split it
            bad = next((ch for ch in v if not " " <= ch <= "~" or ch == ","), None)
            if bad is not None:
                raise CliError(f"value {i + 1} {_short(v)}: {bad!r} cannot be in a TCP field "
                               f"(printable ASCII without commas)")
        click.echo(g.encode_request(code, list(values)).decode())
        return 0
    ints = []
    for i, v in enumerate(values):
        try:
            if len(v) > 40:
                raise ValueError
            ints.append(int(v))
        except ValueError:
            raise CliError(f"value {i + 1} {_short(v)} is not a whole number (of at most 40 "
                           f"digits)") from None
    g = _grammar(revision, profile_path)
    raw = g.encode_request(code, ints, board)
    d = g.decode(raw, board)
    for e in d.errors:
        click.echo(f"warning: {e}", err=True)
    click.echo(raw.hex(" "))
    return 0


def _short(text):
    r = repr(text)
    return r if len(r) <= 40 else f"{r[:30]}... ({len(text)} characters)"
