"""The hostile-input layer: Hypothesis mutates what every CLI entry point reads (a file or an
argument) and each input is held to the user's promise (tests/hostile.py): exit 0, 1 or 2, one
line per error, no traceback, bounded time and memory.

CI runs a bounded number of examples per entry point; HOSTILE_EXAMPLES=N runs N each (the long
run in the README), and HOSTILE_REPORT=FILE writes the totals (inputs, the longest one).
Mutations are of real inputs (the seed vectors, the sample captures, an exported grammar, a
finding file, the default profile): byte flips and splices, and structural ones that keep the
file parseable but put hostile values (huge numbers, deep nesting, wrong types, control
characters, NaN) where the reader expects something else.
"""
from __future__ import annotations

import atexit
import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hostile import assert_handled, run_cli

REPO = Path(__file__).resolve().parent.parent
SAMPLES = sorted((REPO / "captures" / "samples").glob("*.mcap"))
VECTORS = json.loads((REPO / "spec" / "vectors" / "seed-examples.json").read_text())
PROFILE = (REPO / "spec" / "profiles" / "default.toml").read_text()

EXAMPLES = int(os.environ.get("HOSTILE_EXAMPLES", "40"))
HOSTILE = settings(max_examples=EXAMPLES, deadline=None, database=None if EXAMPLES > 1000 else
                   settings.default.database,
                   suppress_health_check=list(HealthCheck))

# --- what every input cost (for the long run's figure) --------------------------------------------

TOTALS = {"inputs": 0, "longest_s": 0.0, "longest": None, "peak_mb": 0.0, "by_entry": {}}


def _report():
    path = os.environ.get("HOSTILE_REPORT")
    if path and TOTALS["inputs"]:
        Path(f"{path}.{os.getpid()}").write_text(json.dumps(TOTALS, indent=1))


atexit.register(_report)


def check(entry, argv, seconds=10.0):
    r = run_cli(argv, seconds)
    TOTALS["inputs"] += 1
    TOTALS["by_entry"][entry] = TOTALS["by_entry"].get(entry, 0) + 1
    if r.seconds > TOTALS["longest_s"]:
        TOTALS["longest_s"], TOTALS["longest"] = round(r.seconds, 4), f"{entry}: {r.argv[:6]}"[:300]
    if r.peak_mb is not None:
        TOTALS["peak_mb"] = max(TOTALS["peak_mb"], round(r.peak_mb, 1))
    assert_handled(r)
    return r


# --- mutations ------------------------------------------------------------------------------------

INTERESTING = [b"\x00", b"\xff", b"\x7f", b"\x80", b"\x02", b"\x03", b"\n", b"\r", b",", b",XX",
               b"9" * 5000, b"-", b"[" * 2000, b"{", b'"', b"\\u0000", b"NaN", b"1e999", b"\xc3\x28"]


@st.composite
def mutated(draw, seed: bytes, max_ops=6):
    data = bytearray(seed)
    for _ in range(draw(st.integers(0, max_ops))):
        op = draw(st.sampled_from(["flip", "set", "insert", "delete", "dup", "truncate", "splice"]))
        n = len(data)
        at = draw(st.integers(0, max(n - 1, 0)))
        if op == "flip" and n:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and n:
            data[at] = draw(st.integers(0, 255))
        elif op == "insert":
            data[at:at] = draw(st.sampled_from(INTERESTING) | st.binary(max_size=16))
        elif op == "delete" and n:
            del data[at:at + draw(st.integers(1, 64))]
        elif op == "dup" and n:
            data[at:at] = data[at:at + draw(st.integers(1, 256))]
        elif op == "truncate":
            del data[at:]
        elif op == "splice" and n:
            other = draw(st.integers(0, max(n - 1, 0)))
            data[at:at + 8] = data[other:other + 8]
    return bytes(data)


HUGE_INT, DEEP = "__HUGE_INT__", "__DEEP__"
hostile_scalar = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(-2**70, 2**70), st.floats(),
    st.text(max_size=30), st.sampled_from(["", "\n", "a\x00b", "x" * 20_000, HUGE_INT, DEEP]))
hostile_value = st.recursive(hostile_scalar, lambda c: st.lists(c, max_size=4) |
                             st.dictionaries(st.text(max_size=8), c, max_size=4), max_leaves=8)


@st.composite
def json_mutated(draw, seed):
    """A copy of `seed` with a few nodes replaced by hostile values, as JSON text."""
    data = json.loads(json.dumps(seed))
    for _ in range(draw(st.integers(1, 4))):
        node, key = _pick(draw, data)
        if node is None:
            data = draw(hostile_value)
            break
        choice = draw(st.sampled_from(["replace", "delete", "add"]))
        if choice == "delete" and isinstance(node, dict):
            node.pop(key, None)
        elif choice == "add" and isinstance(node, dict):
            node[draw(st.text(max_size=8))] = draw(hostile_value)
        else:
            node[key] = draw(hostile_value)
    text = json.dumps(data, allow_nan=True)
    return text.replace(f'"{HUGE_INT}"', "9" * 5000).replace(f'"{DEEP}"', "[" * 50_000 + "]" * 50_000)


def _pick(draw, data):
    """A random (container, key) on a path down from the root; (None, None) for the root."""
    node, key, parent = data, None, None
    for _ in range(draw(st.integers(0, 8))):
        if isinstance(node, dict) and node:
            k = draw(st.sampled_from(sorted(node, key=str)))
        elif isinstance(node, list) and node:
            k = draw(st.integers(0, len(node) - 1))
        else:
            break
        parent, key, node = node, k, node[k]
    return parent, key


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode("utf-8", "surrogateescape"))
    return path


# --- decode ---------------------------------------------------------------------------------------

SERIAL_HEX = [bytes.fromhex(v["hex"]) for v in VECTORS["serial"]]
TCP_TEXT = [v["text"].encode() for v in VECTORS["tcp"]]
BOARD = st.sampled_from([[], ["--board", "power"], ["--board", "drive"]])


@HOSTILE
@given(st.sampled_from(SERIAL_HEX).flatmap(mutated), BOARD, st.booleans(),
       st.sampled_from([[], ["--answer-to", "PN"], ["--answer-to", "AC1"], ["--answer-to", "ZZ"]]))
def test_decode_hex(raw, board, as_json, answer_to):
    check("decode", ["decode", *board, *answer_to, *(["--json"] if as_json else []),
                     raw.hex(" ") or "00"])


@HOSTILE
@given(st.lists(st.text(max_size=12), max_size=6))
def test_decode_hex_tokens_of_any_text(tokens):
    check("decode", ["decode", "--", *tokens])


@HOSTILE
@given(st.sampled_from(TCP_TEXT).flatmap(mutated), st.booleans())
def test_decode_tcp_argument(raw, as_json):
    arg = raw.decode("utf-8", "surrogateescape").replace("\x00", "")  # argv cannot hold NUL
    check("decode", ["decode", "--board", "tcp", *(["--json"] if as_json else []), "--", arg or "DS"])


@HOSTILE
@given(st.lists(st.sampled_from(SERIAL_HEX), min_size=1, max_size=8).map(b"".join).flatmap(mutated),
       BOARD, st.sampled_from([[], ["--summary"], ["--json"], ["--summary", "--json"]]))
def test_decode_stream(tmp_path_factory, data, board, flags):
    path = _write(tmp_path_factory.mktemp("s"), "s.bin", data)
    check("decode --stream", ["decode", "--stream", path, *board, *flags])


@HOSTILE
@given(st.lists(st.sampled_from(TCP_TEXT), min_size=1, max_size=8).map(b"\r\n".join).flatmap(mutated))
def test_decode_tcp_stream(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("s"), "s.txt", data)
    check("decode --stream", ["decode", "--board", "tcp", "--stream", path])


# --- replay ---------------------------------------------------------------------------------------

@HOSTILE
@given(st.sampled_from([p.read_bytes() for p in SAMPLES]).flatmap(lambda b: mutated(b, 4)))
def test_replay_mutated_capture(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("c"), "c.mcap", data)
    check("replay", ["replay", path])


@HOSTILE
@given(st.sampled_from([p.read_bytes() for p in SAMPLES]).flatmap(lambda b: mutated(b, 4)))
def test_export_pcapng_mutated_capture(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("c")
    path = _write(folder, "c.mcap", data)
    check("export pcapng", ["export", "pcapng", path, "-o", folder / "c.pcapng"])


pieces = st.lists(st.tuples(st.sampled_from(["drive", "power", "tcp/0", ""]),
                            st.sampled_from(["host_to_board", "board_to_host", "client_to_module",
                                             "module_to_client", "sideways"]),
                            st.one_of(st.sampled_from(SERIAL_HEX + TCP_TEXT).flatmap(mutated),
                                      st.binary(max_size=40)),
                            st.integers(0, 2**63 - 1)), max_size=30)


@HOSTILE
@given(pieces, st.sampled_from(["drive", "power", "tcp", "nonsense"]))
def test_replay_capture_of_hostile_traffic(tmp_path_factory, items, board):
    """Well-formed files (CRCs right) whose traffic is anything: the reader's checks pass, so
    the replay's own reassembly and judging are what is attacked."""
    from tetra_conformance.captures.writer import CaptureWriter
    path = tmp_path_factory.mktemp("c") / "c.mcap"
    with CaptureWriter(path, board=board) as w:
        for link, direction, data, t in items:
            w.add(link, direction, data, t)
    check("replay", ["replay", path])


@HOSTILE
@given(pieces, st.sampled_from(["drive", "power", "tcp", "nonsense"]))
def test_export_pcapng_of_hostile_traffic(tmp_path_factory, items, board):
    """Well-formed captures of any links, directions, times and bytes, exported."""
    from tetra_conformance.captures.writer import CaptureWriter
    folder = tmp_path_factory.mktemp("c")
    with CaptureWriter(folder / "c.mcap", board=board) as w:
        for link, direction, data, t in items:
            w.add(link, direction, data, t)
    check("export pcapng", ["export", "pcapng", folder / "c.mcap", "-o", folder / "c.pcapng"])


# --- import hexlog --------------------------------------------------------------------------------

hexlog_line = st.tuples(
    st.sampled_from(["", "12:00:01.250 ", "3.250 ", "99999999999999999999 ", "0:0:0 ", "1e9 ", "-1 "]),
    st.sampled_from(["<<— ", "—>> ", "<<- ", "->> ", ">> ", "<< ", "?? "]),
    st.sampled_from([v["hex"] for v in VECTORS["serial"]] + ["[02] 43 47 [03] 07", "zz", ""]),
).map("".join)


@HOSTILE
@given(st.lists(hexlog_line, min_size=1, max_size=12).map("\n".join)
       .map(lambda s: s.encode()).flatmap(lambda b: mutated(b, 3)))
def test_import_hexlog(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("h")
    log = _write(d, "tool.log", data)
    out = d / "out.mcap"
    r = check("import hexlog", ["import", "hexlog", log, "-o", out, "--board", "drive"])
    assert out.exists() == (r.rc == 0), "a failed import left a file, or a good one none"


# --- import socat, strace, interceptty, usb-pcap ---------------------------------------------------
# Seeds are logs as each tool writes them (tests/log_formats.py) of the seed vectors' frames; the
# composed lines put hostile values where each reader expects a number, a string or a stamp.

def _log_events():
    from log_formats import T0_NS
    return [(T0_NS + i * 2_000_000, "host_to_board" if i % 2 == 0 else "board_to_host", raw)
            for i, raw in enumerate(SERIAL_HEX[:10])]


def _usb_seeds():
    import tempfile

    from log_formats import Adapter, usb_session, write_usb
    from tetra_conformance.conformance.reference_impl.serial_server import make_board
    out = []
    with tempfile.TemporaryDirectory() as d:
        for kind, linktype, pcapng in (("ftdi", 220, True), ("ftdi", 189, False), ("cdc-acm", 249, False)):
            a = Adapter(kind)
            usb_session(a, make_board("drive"), SERIAL_HEX[:3], others=True)
            out.append(write_usb(Path(d) / "s", a.events, linktype=linktype, pcapng=pcapng).read_bytes())
    return out


def _import_check(tmp_path_factory, fmt, data, options=()):
    d = tmp_path_factory.mktemp("i")
    log = _write(d, f"log.{fmt}", data)
    out = d / "out.mcap"
    r = check(f"import {fmt}", ["import", fmt, log, "-o", out, "--board", "drive", *options])
    assert out.exists() == (r.rc == 0), "a failed import left a file, or a good one none"
    assert not list(d.glob(".*partial")), "a partial capture was left behind"


def _text_seeds():
    from log_formats import interceptty_log, socat_log, strace_log
    ev = _log_events()
    return {"socat": [socat_log(ev), socat_log(ev, hex_only=True), socat_log(ev, fraction="nano9")],
            "strace": [strace_log(ev), strace_log(ev, unfinished_reads=True, times="ttt", pid_style="bracket"),
                       strace_log(ev, escape="default", pid_style="none")],
            "interceptty": [interceptty_log(ev), interceptty_log(ev, stamps=True)]}


TEXT_SEEDS = _text_seeds()
USB_SEEDS = _usb_seeds()
NUMBER = st.sampled_from(["0", "1", "5", "12", "999999999999", "9" * 25, "-1", ""])
socat_line = st.one_of(
    st.tuples(st.sampled_from([">", "<", "?"]),
              st.sampled_from(["2026/12/17 10:00:00", "2026/13/45 99:99:99", "0000/00/00 00:00:00",
                               "9999/12/31 23:59:59"]),
              st.sampled_from(["123456", "000123456", "999999999", "1"]), NUMBER, NUMBER, NUMBER)
    .map(lambda t: f"{t[0]} {t[1]}.{t[2]}  length={t[3]} from={t[4]} to={t[5]}"),
    st.sampled_from([" 02 43 47 03 07" + " " * 33 + "  .CG..", " 02", " zz 43", " 0", "--", "", "text",
                     " " + " 41" * 40]))
strace_line = st.tuples(
    st.sampled_from(["", "4242 ", "[pid  4243] ", "99999999999 "]),
    st.sampled_from(["", "10:00:00.000100 ", "1797000000.000100 ", "25:61:61.1 ", "0.000001 ",
                     "99999999999999.9 "]),
    st.sampled_from(['openat(AT_FDCWD, "/dev/ttyUSB0", O_RDWR) = 3', 'open("\\x2f\\x64", O_RDWR) = 3',
                     'write(3, "\\x02\\x43\\x47\\x03\\x07", 5) = 5 <0.000010>',
                     'read(3, "\\x02\\x30"..., 4096) = 4', 'read(3,  <unfinished ...>',
                     '<... read resumed>"\\x02\\x30\\x03\\x33", 4096) = 4',
                     'read(3, "\\2CG\\3\\7", 5) = 5', 'read(3, "\\xzz", 1) = 1',
                     'writev(3, [{iov_base="\\x02", iov_len=1}, ...], 2) = 2',
                     'read(3, 0x7ffd, 4096) = -1 EAGAIN (Resource temporarily unavailable)',
                     'dup2(3, 7) = 7', 'close(3) = 0', 'clone(child_stack=NULL) = 4243',
                     'fcntl(3, F_DUPFD, 0) = 9', 'read(3</dev/ttyUSB0>, "\\x02", 1) = 1',
                     'write(3, "unclosed, 5) = 5', 'read(3, "\\x02", 1) = 99999999999999999999',
                     '+++ exited with 0 +++', "--- SIGCHLD {si_signo=SIGCHLD} ---", "read(", ""])).map("".join)
interceptty_line = st.tuples(
    st.sampled_from(["", "[97000000:123456]   ", "[9700000000:1]   ", "[99999999999:0] ", "    "]),
    st.sampled_from(["< ", "> \t", "> ", "? "]),
    st.sampled_from(["0x02", "0x43 (C)", "0xzz", "0x0", "0x41 ([STX])", ""])).map("".join)


@HOSTILE
@given(st.one_of(st.sampled_from(TEXT_SEEDS["socat"]).map(str.encode).flatmap(lambda b: mutated(b, 4)),
                 st.lists(socat_line, min_size=1, max_size=14).map("\n".join).map(str.encode)),
       st.sampled_from([[], ["--host-side", "right"]]))
def test_import_socat(tmp_path_factory, data, options):
    _import_check(tmp_path_factory, "socat", data, options)


@HOSTILE
@given(st.one_of(st.sampled_from(TEXT_SEEDS["strace"]).map(str.encode).flatmap(lambda b: mutated(b, 4)),
                 st.lists(strace_line, min_size=1, max_size=14).map("\n".join).map(str.encode)),
       st.sampled_from([["--device", "/dev/ttyUSB0"], ["--fd", "3"], ["--device", "/dev/null"]]))
def test_import_strace(tmp_path_factory, data, options):
    _import_check(tmp_path_factory, "strace", data, options)


@HOSTILE
@given(st.one_of(st.sampled_from(TEXT_SEEDS["interceptty"]).map(str.encode).flatmap(lambda b: mutated(b, 4)),
                 st.lists(interceptty_line, min_size=1, max_size=20).map("\n".join).map(str.encode)))
def test_import_interceptty(tmp_path_factory, data):
    _import_check(tmp_path_factory, "interceptty", data)


@HOSTILE
@given(st.sampled_from(USB_SEEDS).flatmap(lambda b: mutated(b, 4)),
       st.sampled_from([[], ["--device", "1.5"], ["--adapter", "ftdi"], ["--adapter", "raw"],
                        ["--endpoints", "0x81,0x02"], ["--device", "99999.1"], ["--endpoints", "1,2"]]))
def test_import_usb_pcap(tmp_path_factory, data, options):
    _import_check(tmp_path_factory, "usb-pcap", data, options)


# --- spec diff: grammar files and approval files --------------------------------------------------

def _snapshot():
    from tetra_conformance.spec.snapshot import snapshot
    return snapshot("manual")


SNAPSHOT = _snapshot()
SNAPSHOT_TEXT = json.dumps(SNAPSHOT).encode()


@HOSTILE
@given(st.one_of(json_mutated(SNAPSHOT).map(str.encode), mutated(SNAPSHOT_TEXT, 3)),
       st.booleans(), st.sampled_from([[], ["--json"], ["--format", "github"]]))
def test_spec_diff_grammar_file(tmp_path_factory, data, first, flags):
    path = _write(tmp_path_factory.mktemp("g"), "g.json", data)
    sides = [path, "2024-01-25"] if first else ["manual", path]
    check("spec diff", ["spec", "diff", *sides, *flags])


approval_entry = st.dictionaries(st.sampled_from(["change", "why", "other"]),
                                 st.one_of(st.text(max_size=20), st.integers(), st.lists(st.text(max_size=3)),
                                           st.sampled_from(["tcp.LDL:added", "drive.CG:removed"])),
                                 max_size=3)


def _toml(entries):
    out = []
    for e in entries:
        out.append("[[approve]]")
        for k, v in e.items():
            out.append(f"{k} = {json.dumps(v)}")  # JSON strings, ints and arrays are TOML too
    return "\n".join(out) + "\n"


@HOSTILE
@given(st.lists(approval_entry, max_size=4).map(_toml).map(str.encode).flatmap(lambda b: mutated(b, 3)))
def test_spec_diff_approval_file(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("a"), "ok.toml", data)
    check("spec diff --approve", ["spec", "diff", "manual", "2024-01-25", "--approve", path])


# --- fuzz --replay: finding files -----------------------------------------------------------------

FINDING = {
    "finding": "no-answer: x", "rule": "no-answer", "board": "drive", "target": "model", "faults": [],
    "profile": "default", "revision": "manual", "seed": 0, "case": 3,
    "input_hex": "02 43 47 03 07", "written_hex": "02 43 47 03 07",
    "input": {"kind": "byte-by-byte", "base": "CG", "notes": [],
              "chunks": [{"hex": "02 43", "pause_s": 0.01}, {"hex": "47 03 07", "pause_s": 0.0}]},
    "length": 5, "original_length": 5, "confirmed": True, "expected": [], "got": [],
}


@HOSTILE
@given(st.one_of(json_mutated(FINDING).map(str.encode), mutated(json.dumps(FINDING).encode(), 3)))
def test_fuzz_replay_finding_file(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("f"), "f.json", data)
    check("fuzz --replay", ["fuzz", "drive", "--target", "model", "--replay", path])


# --- profile files --------------------------------------------------------------------------------

def _profile_values():
    import tomllib
    return tomllib.loads(PROFILE)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return repr(v) if v == v and abs(v) != float("inf") else "nan"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return json.dumps(str(v))


PROFILE_KEYS = [(s, k) for s, t in _profile_values().items() if isinstance(t, dict)
                for k, v in t.items() if not isinstance(v, dict)]
def _profile_toml(pairs):
    sections = {}
    for (s, k), v in pairs:
        sections.setdefault(s, {})[k] = 10**30 if v in (HUGE_INT, DEEP) else v
    return "\n".join(f"[{s}]\n" + "\n".join(f"{k} = {_toml_value(v)}" for k, v in kv.items())
                     for s, kv in sections.items())


profile_override = st.lists(st.tuples(st.sampled_from(PROFILE_KEYS), hostile_scalar), min_size=1,
                            max_size=3).map(_profile_toml)


@HOSTILE
@given(st.one_of(profile_override.map(str.encode), mutated(PROFILE.encode(), 3)),
       st.sampled_from([["decode", "--board", "drive", "02 43 47 03 07"],
                        ["decode", "--board", "tcp", "DS,2,1,STATUS,XX"],
                        ["replay", str(REPO / "captures" / "samples" / "drive-every-command.mcap")],
                        ["fuzz", "drive", "--target", "model", "--cases", "5"]]))
def test_profile_file(tmp_path_factory, data, command):
    d = tmp_path_factory.mktemp("p")
    path = _write(d, "p.toml", data)
    argv = [*command, "--profile", path]
    if command[0] == "fuzz":
        argv += ["--findings", d / "f"]
    check("--profile", argv)


# --- arguments: encode's values, --revision everywhere --------------------------------------------

argv_text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
                    max_size=12) | st.sampled_from(["9" * 5000, "\udcff", "-1", "1e999", "nan", ""])


@HOSTILE
@given(st.sampled_from([("tcp", "SPEED"), ("tcp", "MSV"), ("tcp", "ZZZ"), ("drive", "BE"),
                        ("power", "PO"), ("drive", "ZZ")]), st.lists(argv_text, max_size=4))
def test_encode_values(board_code, values):
    board, code = board_code
    check("encode", ["encode", "--board", board, code, "--", *values])


@HOSTILE
@given(argv_text, st.sampled_from([
    ["decode", "02 43 47 03 07"], ["decode", "--board", "tcp", "DS,2,1,STATUS,XX"],
    ["encode", "--board", "tcp", "STATUS"], ["encode", "--board", "drive", "CG"], ["spec"],
    ["replay", str(REPO / "captures" / "samples" / "tcp-manual-examples.mcap")],
    ["fuzz", "drive", "--target", "model", "--cases", "2"]]))
def test_revision_argument(tmp_path_factory, revision, command):
    argv = [*command, "--revision", revision]
    if command[0] == "fuzz":
        argv += ["--findings", tmp_path_factory.mktemp("f") / "f"]
    check("--revision", argv)


# --- run JSON: report, coverage, check --baseline -------------------------------------------------

RUN = json.loads((REPO / "tests" / "data" / "run-drive-late.json").read_text())
RUN_TEXT = json.dumps(RUN).encode()
HALF = settings(HOSTILE, max_examples=max(4, EXAMPLES // 2))  # (the default suite's time)
run_file = st.one_of(json_mutated(RUN).map(str.encode), mutated(RUN_TEXT, 3))


@HALF
@given(run_file, st.sampled_from([[], ["--json", "out.json"], ["--junit", "out.xml"]]))
def test_report_run_file(tmp_path_factory, data, flags):
    d = tmp_path_factory.mktemp("r")
    path = _write(d, "run.json", data)
    r = check("report", ["report", path, *[d / f if f.startswith("out") else f for f in flags]])
    if r.rc in (0, 1) and "--junit" in flags:
        import xml.etree.ElementTree as ET
        ET.parse(d / "out.xml")  # whatever the ids held, the file is XML


@settings(HOSTILE, max_examples=max(4, EXAMPLES // 8))  # a site with plots costs a second
@given(run_file)
def test_report_site_of_a_run_file(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("r")
    path = _write(d, "run.json", data)
    check("report --html", ["report", path, "--baseline", REPO / "tests" / "data" / "run-drive-late.json",
                            "--html", d / "site"], seconds=120.0)  # (plots, on a loaded machine)


@HALF
@given(run_file)
def test_coverage_run_file(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("c"), "run.json", data)
    check("coverage", ["coverage", path])


@HALF
@given(st.one_of(run_file, st.lists(st.text(max_size=20), max_size=5).map("\n".join).map(str.encode)
                 .flatmap(lambda b: mutated(b, 3))))
def test_check_baseline_file(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("b"), "base.json", data)
    # a case filter that matches nothing: the baseline is read first, the suite never runs
    r = check("check --baseline", ["check", "drive", "--target", "model", "--baseline", path,
                                   "--case", "NO-SUCH-CASE"])
    assert r.rc == 2


@HALF
@given(st.sampled_from([p.read_bytes() for p in SAMPLES]).flatmap(lambda b: mutated(b, 4)))
def test_coverage_capture(tmp_path_factory, data):
    path = _write(tmp_path_factory.mktemp("c"), "c.mcap", data)
    check("coverage", ["coverage", path])


@HALF
@given(st.dictionaries(st.sampled_from(["board", "revision", "profile", "layout", "x"]),
                       st.text(max_size=12) | st.sampled_from(["power", "tcp", "manual", "\x00"]),
                       max_size=4))
def test_coverage_capture_metadata(tmp_path_factory, meta):
    from mcap.writer import Writer
    path = tmp_path_factory.mktemp("m") / "m.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="tetra", library="attacker")
        w.add_metadata("tetra", meta)
        w.finish()
    check("coverage", ["coverage", path])


# --- profile diff ---------------------------------------------------------------------------------

@HALF
@given(st.one_of(profile_override.map(str.encode), mutated(PROFILE.encode(), 3)), st.booleans())
def test_profile_diff_file(tmp_path_factory, data, as_json):
    path = _write(tmp_path_factory.mktemp("p"), "p.toml", data)
    check("profile diff", ["profile", "diff", "default", path, *(["--json"] if as_json else [])])


# --- a board's state folder (serve --state): its saved parameters ---------------------------------

@HALF
@given(st.one_of(json_mutated({"parameters": {"30": 5000, "5": 377}}).map(str.encode),
                 st.binary(max_size=40)))
def test_board_state_file(tmp_path_factory, data):
    """The saved parameters are read when a board starts (`serve --state DIR`): a bad file is
    one RuntimeError naming it (serve turns it into exit 2), never a crash."""
    from tetra_conformance.conformance.reference_impl.serial_server import make_board
    d = tmp_path_factory.mktemp("s")
    _write(d, "drive-parameters.json", data)
    try:
        make_board("drive", state_dir=d)
    except RuntimeError as exc:
        assert str(exc).startswith(str(d)) and "\n" not in str(exc)


# --- the results database ------------------------------------------------------------------------

def _results_db(d):
    """A real results database: a check run (the late-answer run file, row by row as check
    writes it) and a fuzz campaign with a finding."""
    from tetra_conformance.conformance.resultsdb import ResultsDB, RunWriter
    from tetra_conformance.conformance.resultsdb.check_runs import case_row, exchange_rows, run_fields
    path = d / "seed.sqlite"
    db = ResultsDB(path)
    w = RunWriter.begin(db, "check", RUN, total=len(RUN["cases"]))
    for i, c in enumerate(RUN["cases"]):
        row, ex = case_row(c, 0.1 * i)
        w.case(i, row, ex)
    w.run_exchanges(exchange_rows(RUN.get("restore_frames") or []))
    w.finish("done", 1, **run_fields(RUN))
    f = RunWriter.begin(db, "fuzz", {"board": "drive", "target": "model", "seed": 5}, total=10)
    for i in range(10):
        f.case_row(i, (str(i), "valid", None, "fail" if i == 4 else "pass", "wrong-answer" if i == 4 else None,
                       None, None, None, "XB", 0.0, 0.001, 0.2, None),
                   ((0, "sent", "test", "XB", 0.0, SERIAL_HEX[0], None, None, None, None),
                    (0, "received", "test", "XB", 0.0, b"0", 0.2, 0.2, 0.0, None)))
    f.finding(0, {"status": "confirmed", "rule": "wrong-answer", "cause": "flag", "detail": "got 0x30",
                  "case_index": 4, "count": 3, "input": b"XB10450", "expected": ["flag 0x32"],
                  "got": [[0.2, "02 30 03 33"]], "replay": "tetra-conform fuzz drive --replay x.json",
                  "file": "x.json", "data": {"original_length": 22}})
    f.update(state={"next_case": 10}, progress={"causes": [["wrong-answer", 3]], "findings": 1})
    f.finish("done", 1, summary={"cases": 10})
    db.close()
    return path.read_bytes()


_SEED_DB = {}


def _seed_db(tmp_path_factory):
    if "bytes" not in _SEED_DB:
        _SEED_DB["bytes"] = _results_db(tmp_path_factory.mktemp("seed"))
    return _SEED_DB["bytes"]


def _read_db(path, entry):
    for argv in (["runs", "--db", path], ["runs", "show", "1", "--db", path],
                 ["runs", "show", "2", "--db", path, "--json"], ["report", "--db", path, "1"]):
        check(entry, argv)


@HALF
@given(st.data())
def test_results_db_file(tmp_path_factory, data):
    """The database's bytes mutated: every reader (and a run writing into it) ends in 0/1/2."""
    d = tmp_path_factory.mktemp("db")
    path = _write(d, "r.sqlite", data.draw(mutated(_seed_db(tmp_path_factory), 8)))
    _read_db(path, "results db")
    if data.draw(st.integers(0, 7)) == 0:   # a run written into it (an in-process campaign)
        check("results db write", ["fuzz", "drive", "--target", "model", "--cases", "5", "--db", path,
                                   "--findings", d / "f"], seconds=30.0)


DB_CELLS = [("runs", c) for c in ("kind", "board", "target", "label", "faults", "status", "total", "done",
                                  "summary", "extra", "options", "state", "progress", "elapsed_s", "pid",
                                  "heartbeat", "started", "seed")] + \
    [("cases", c) for c in ("id", "verdict", "detail", "extra", "seconds", "seq", "response_ms")] + \
    [("exchanges", c) for c in ("data", "extra", "first_byte_ms", "n", "direction", "case_seq")] + \
    [("findings", c) for c in ("rule", "input", "data", "count", "detail", "n")]
db_value = st.one_of(st.none(), st.integers(-2**63, 2**63 - 1), st.floats(), st.binary(max_size=64),
                     st.text(max_size=40), st.sampled_from(["x" * 200_000, "{", "[" * 5000, "9" * 5000,
                                                            '{"next_case": "many"}', '["a", 1]', "<script>"]),
                     hostile_value.map(lambda v: json.dumps(v, allow_nan=True)))


@HALF
@given(st.lists(st.tuples(st.sampled_from(DB_CELLS), db_value), min_size=1, max_size=4))
def test_results_db_hostile_values(tmp_path_factory, cells):
    """Values of any type where the tool wrote others: the readers, the live pages and --resume
    say which run and column, in one line."""
    import sqlite3
    from tetra_conformance.conformance.resultsdb import DBError, ResultsDB
    from tetra_conformance.conformance.web import pages
    d = tmp_path_factory.mktemp("db")
    path = _write(d, "r.sqlite", _seed_db(tmp_path_factory))
    c = sqlite3.connect(path)
    for (table, col), value in cells:
        try:
            c.execute(f"UPDATE {table} SET {col} = ? WHERE rowid = (SELECT MIN(rowid) FROM {table})", (value,))
        except sqlite3.IntegrityError:   # (a NOT NULL of our schema; a hostile file need not have it)
            pass
    c.commit()
    c.close()
    _read_db(path, "results db values")
    check("results db resume", ["fuzz", "--resume", "2", "--db", path])
    try:
        db = ResultsDB(path, create=False)
    except DBError:
        return
    try:
        for page in (lambda: pages.index_page(db), lambda: pages.run_page(db, 1),
                     lambda: pages.run_page(db, 2), lambda: pages.check_case_page(db, 1, 0)):
            try:
                text = page()
            except DBError as exc:
                assert "\n" not in str(exc)
            else:
                assert text is None or "<script>" not in text
    finally:
        db.close()


# --- every command that reads a file is mutated here ----------------------------------------------

# (command, option) -> the tests above that mutate what it reads. `*` is any command: --profile
# goes through one loader (conformance/cli/common.open_profile), attacked under four commands.
READERS = {
    ("decode", "stream_file"): ["test_decode_stream", "test_decode_tcp_stream"],
    ("*", "profile_path"): ["test_profile_file"],
    ("profile learn", "reference_profile"): ["test_profile_file"],
    ("check", "reference_profile"): ["test_profile_file"],
    ("spec diff", "a"): ["test_spec_diff_grammar_file"], ("spec diff", "b"): ["test_spec_diff_grammar_file"],
    ("spec diff", "approve_path"): ["test_spec_diff_approval_file"],
    ("serve", "state_dir"): ["test_board_state_file"],
    ("check", "baseline_path"): ["test_check_baseline_file"],
    ("fuzz", "replay_path"): ["test_fuzz_replay_finding_file"],
    ("replay", "files"): ["test_replay_mutated_capture", "test_replay_capture_of_hostile_traffic"],
    ("export pcapng", "capture"): ["test_export_pcapng_mutated_capture", "test_export_pcapng_of_hostile_traffic"],
    ("import", "file"): ["test_import_hexlog", "test_import_socat", "test_import_strace",
                         "test_import_interceptty", "test_import_usb_pcap"],
    ("report", "runs"): ["test_report_run_file", "test_report_site_of_a_run_file"],
    ("report", "baseline_path"): ["test_report_site_of_a_run_file"],
    ("coverage", "inputs"): ["test_coverage_run_file", "test_coverage_capture",
                             "test_coverage_capture_metadata"],
    ("profile diff", "a"): ["test_profile_diff_file"], ("profile diff", "b"): ["test_profile_diff_file"],
    # --db goes through one opener (conformance/resultsdb/store.py) under every command
    ("*", "db_path"): ["test_results_db_file", "test_results_db_hostile_values"],
}
# Options of a file type that name what a command writes, not what it reads.
WRITTEN = {("record", "output"), ("import", "output"), ("fuzz", "findings_dir"), ("export pcapng", "output")}
# Options that name a file as a plain string (a NAME|FILE, a revision or a file): found by name.
FILE_STRINGS = {"a", "b", "reference_profile"}


def _commands():
    import click
    from tetra_conformance.conformance.cli import _register, cli
    _register()

    def walk(cmd, path):
        if isinstance(cmd, click.Group):
            for name, sub in cmd.commands.items():
                yield from walk(sub, path + [name])
        else:
            yield " ".join(path), cmd
    return list(walk(cli, []))


def test_every_command_that_reads_a_file_is_mutated_by_this_layer():
    import click
    from tetra_conformance.conformance.cli.common import HtmlDir, OutputPath
    here = globals()
    readers = []
    for name, cmd in _commands():
        for p in cmd.params:
            is_file = isinstance(p.type, (click.Path, click.File)) and not isinstance(p.type, (OutputPath, HtmlDir))
            if (is_file or p.name in FILE_STRINGS) and (name, p.name) not in WRITTEN:
                readers.append((name, p.name))
    missing = [r for r in readers if r not in READERS and ("*", r[1]) not in READERS]
    assert not missing, f"commands that read a file this layer never mutates: {missing}"
    for key, tests in READERS.items():
        for t in tests:
            assert callable(here.get(t)), f"{key}: no test {t}"
    assert ("report", "runs") in readers  # the enumeration finds file options at all
