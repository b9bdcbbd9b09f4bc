"""Targets that crash, hang or reboot (transport/supervisor.py): each way a target goes away is
told apart on real processes and sockets; crash reports are read from real sanitizers, panics
and tracebacks; `check` fails the case a target died in with the death as its cause, restarts it
and judges every later case (or skips them, saying why, where it cannot restart it); a board that
reboots is recorded as a reboot; every program the harness starts ends with the harness.

The C programs are built here with gcc under AddressSanitizer (skipped, saying so, where there
is no gcc). The module's probe and its answers are passed in from spec/tcp_module.py."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tetra_conformance.conformance.reference_impl.board import REBOOT_SILENCE_S
from tetra_conformance.conformance.reference_impl.clock import ManualClock
from tetra_conformance.conformance.reference_impl.serial_server import make_board
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec import serial_grammar
from tetra_conformance.spec.tcp_module import END_MARKER, NAK, tcp_grammar
from tetra_conformance.transport import TcpStream
from tetra_conformance.transport.crash_report import read_crash_report
from tetra_conformance.transport.supervisor import Probe, StartError, Supervisor

HERE = Path(__file__).parent
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="no gcc here: the sanitizer reports are read "
                                                  "from programs built with gcc -fsanitize=address")
REV = "2024-01-25"


def cli(*args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd)


def marked_line(path: Path, marker: str) -> int:
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if marker in line)


def _gcc(source: Path, out: Path, *defines):
    r = subprocess.run([GCC, "-g", "-O0", "-fno-omit-frame-pointer", "-fsanitize=address,undefined",
                        *defines, str(source), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def _c_string(data: bytes) -> str:
    return '"' + data.decode().replace("\\", "\\\\").replace('"', '\\"') + '"'


@pytest.fixture(scope="module")
def asan_module(tmp_path_factory):
    """The C module, its protocol from the grammar: the probe, its answer, NAK, the end marker."""
    if GCC is None:
        pytest.skip("no gcc here: the sanitizer reports are read from programs built with gcc")
    g = tcp_grammar(REV)
    status = g.lookup("STATUS")
    answer = g.encode_response("STATUS", [f.lo if f.lo is not None else 0 for f in status.data])
    return _gcc(HERE / "asan_module.c", tmp_path_factory.mktemp("c") / "asan_module",
                f"-DPROBE={_c_string(g.encode_request('STATUS'))}", f"-DANSWER={_c_string(answer)}",
                f"-DREFUSED={_c_string(NAK)}", f"-DEND={_c_string(END_MARKER)}")


# --- crash reports, from the real thing -----------------------------------------------------

@needs_gcc
def test_sanitizer_reports_name_the_error_and_the_programs_own_line(tmp_path):
    src = HERE / "sanitizer_errors.c"
    prog = _gcc(src, tmp_path / "sanitizer_errors")
    expect = {"ubsan": ("UndefinedBehaviorSanitizer", "signed integer overflow", "UBSAN_LINE", None),
              "leak": ("LeakSanitizer", "detected memory leaks", "LEAK_LINE", "main"),
              "use-after-free": ("AddressSanitizer", "heap-use-after-free", "UAF_LINE", "main")}
    for mode, (kind, error, marker, func) in expect.items():
        err = subprocess.run([str(prog), mode], capture_output=True, text=True).stderr
        r = read_crash_report(err)
        assert r is not None, (mode, err)
        assert (r.kind, r.error_kind, os.path.basename(r.file), r.line) == \
            (kind, error, "sanitizer_errors.c", marked_line(src, marker)), (mode, r)
        assert r.function == func, (mode, r)
        assert "0x" not in r.site and r.site.startswith(kind), r.site   # stable across runs


def test_python_tracebacks_and_faulthandler_dumps_name_the_last_own_frame(tmp_path):
    script = tmp_path / "server.py"
    script.write_text(textwrap.dedent("""\
        import faulthandler, ctypes, json, sys
        faulthandler.enable()
        def parse(text):
            return json.loads(text)          # the standard library raises: not the bug's place
        def segfault():
            ctypes.string_at(0)
        if sys.argv[1] == "raise":
            parse("{")
        segfault()
        """))
    err = subprocess.run([sys.executable, str(script), "raise"], capture_output=True, text=True).stderr
    r = read_crash_report(err)
    assert (r.kind, r.error_kind, r.file, r.line, r.function) == \
        ("Python traceback", "json.decoder.JSONDecodeError", str(script), 4, "parse"), r
    done = subprocess.run([sys.executable, str(script), "crash"], capture_output=True, text=True)
    assert done.returncode == -signal.SIGSEGV
    r = read_crash_report(done.stderr)
    assert (r.kind, r.error, r.line, r.function) == ("Fatal Python error", "Segmentation fault", 6,
                                                      "segfault"), r


@pytest.mark.skipif(shutil.which("rustc") is None, reason="no rustc here to build a program that panics")
def test_a_rust_panic_names_its_message_and_line(tmp_path):
    src = tmp_path / "panics.rs"
    src.write_text("fn parse(v: &[u8], i: usize) -> u8 { v[i] }\n"
                   "fn main() { let v = vec![1u8, 2]; println!(\"{}\", parse(&v, 7)); }\n")
    built = subprocess.run(["rustc", "-g", str(src), "-o", str(tmp_path / "panics")],
                           capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    for backtrace in ("0", "1"):
        err = subprocess.run([str(tmp_path / "panics")], capture_output=True, text=True,
                             env=dict(os.environ, RUST_BACKTRACE=backtrace)).stderr
        r = read_crash_report(err)
        assert (r.kind, os.path.basename(r.file), r.line) == ("Rust panic", "panics.rs", 1), (err, r)
        assert r.error.startswith("index out of bounds")


def test_text_that_is_no_crash_report_reads_as_none():
    for text in ("", "listening on 127.0.0.1:5100\n", "warning: ERROR seen\nTraceback: none\n",
                 "error: cannot listen on 127.0.0.1:5100: Address already in use\n"):
        assert read_crash_report(text) is None, text


# --- how a target went away, on real processes --------------------------------------------------

PROBE = Probe.for_board("tcp", REV)


def _sleeper_server(tmp_path, answer=False):
    """A program that listens on a port it prints first, and answers nothing (hangs)."""
    script = tmp_path / "hang.py"
    script.write_text(textwrap.dedent(f"""\
        import socket, time
        s = socket.socket(); s.bind(("127.0.0.1", 0)); s.listen(8)
        print("listening on 127.0.0.1:%d" % s.getsockname()[1], flush=True)
        conns = []
        while True:
            c, _ = s.accept(); conns.append(c)
            if {answer!r}:
                c.recv(100); c.sendall({NAK!r})
        """))
    return [sys.executable, str(script)]


def test_a_crash_is_its_signal_and_what_the_program_said(tmp_path):
    cmd = [sys.executable, "-m", "tetra_conformance", "serve", "tcp", "--port", "{port}",
           "--fault", "null-param-crash", "--state", str(tmp_path)]
    with Supervisor("tcp", PROBE, target_cmd=cmd, restart_wait=2) as sup:
        a = sup.start()
        stream = TcpStream(a.host, a.port)
        assert sup.diagnose(stream) is None                       # alive
        stream.write(b"DS,3,2,DOC,1" + END_MARKER)                # too few parameters
        death = sup.diagnose(stream)
        assert death.how == "crashed" and death.signal == "SIGSEGV" and not death.recovered
        assert death.report.kind == "Fatal Python error" and death.report.function == "_null_param_read"
        assert death.text.startswith("crashed: SIGSEGV; Fatal Python error: Segmentation fault at "
                                     "tcp_server.py:")
        assert "has too few parameters" in death.stderr_tail
        old = a.port
        b = sup.restart()                                          # a fresh start, a new port
        assert b.port != old and sup.diagnose(TcpStream(b.host, b.port)) is None
        stream.close()


def test_a_hung_program_is_hung_and_one_that_prints_its_address_is_found_there(tmp_path):
    with Supervisor("tcp", PROBE, target_cmd=_sleeper_server(tmp_path), start_timeout=1.5,
                    restart_wait=0.5) as sup:
        with pytest.raises(StartError, match="did not answer STATUS at 127.0.0.1:[0-9]+ within 1.5 s"):
            sup.start()
    with Supervisor("tcp", PROBE, target_cmd=_sleeper_server(tmp_path, answer=True),
                    restart_wait=0.5) as sup:
        a = sup.start()                                # the address from its first line
        stream = TcpStream(a.host, a.port)
        stream.write(b"x")
        os.kill(sup.program.proc.pid, signal.SIGSTOP)  # alive, and answering nobody
        try:
            death = sup.diagnose(stream)
        finally:
            os.kill(sup.program.proc.pid, signal.SIGCONT)
        assert death.how == "hung" and "its program is alive" in death.text, death.text
        stream.close()


def test_a_dropped_connection_is_stopped_until_reopened_and_a_closed_port_is_refused():
    server, (host, port), stop = start_tcp_thread(faults=["token-table-16"], quiet=True)
    sup = Supervisor("tcp", PROBE, target=f"{host}:{port}", restart_wait=0.3)
    sup.start()
    stream = TcpStream(host, port)
    try:
        stream.write(b"DS,18,2,OUT," + b"0," * 16 + b"XX")     # 20 tokens kill its handler
        death = sup.diagnose(stream)
        assert death.how == "stopped-until-reopened" and death.recovered, death.text
        assert sup.diagnose(stream) is None                       # reconnected: it answers
        stop()
        death = sup.diagnose(stream)
        assert death.how == "refused" and not death.recovered and "refused" in death.text
        assert not sup.restartable
    finally:
        stream.close()
        stop()


def test_start_errors_say_what_the_program_said():
    exits = [sys.executable, "-c", "import sys; print('cannot open the flash image', file=sys.stderr); "
                                   "sys.exit(3)"]
    with pytest.raises(StartError, match=r"exited before printing its address \(exit status 3\).*"
                                         r"cannot open the flash image"):
        Supervisor("tcp", PROBE, target_cmd=exits, start_timeout=5).start()
    with pytest.raises(StartError, match="its first line 'hello' names no address"):
        Supervisor("tcp", PROBE, target_cmd=[sys.executable, "-c", "print('hello'); import time; "
                                                                   "time.sleep(9)"]).start()
    with pytest.raises(StartError, match="cannot run"):
        Supervisor("tcp", PROBE, target_cmd="/nonexistent/firmware {port}").start()


def test_every_program_ends_with_the_harness_even_when_the_harness_is_killed(tmp_path):
    pidfile = tmp_path / "target.pid"
    harness = tmp_path / "harness.py"
    harness.write_text(textwrap.dedent(f"""\
        import sys, time
        from tetra_conformance.transport.supervisor import Probe, Supervisor
        sup = Supervisor("tcp", Probe.for_board("tcp"), target_cmd=[sys.executable, "-m",
                         "tetra_conformance", "serve", "tcp", "--port", "{{port}}"])
        sup.start()
        open({str(pidfile)!r}, "w").write(str(sup.program.proc.pid))
        print("started", flush=True)
        time.sleep(60)
        """))
    for sig in (signal.SIGTERM, signal.SIGKILL):
        p = subprocess.Popen([sys.executable, str(harness)], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "started"
        target = int(pidfile.read_text())
        p.send_signal(sig)
        p.wait(10)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and _alive(target):
            time.sleep(0.05)
        assert not _alive(target), f"the target outlived a harness ended by {sig.name}"


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie waiting for init to reap it has ended
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


# --- check, as a vendor runs it -----------------------------------------------------------------

@needs_gcc
def test_check_against_a_module_built_with_asan_names_the_bug_and_judges_the_cases_after(asan_module, tmp_path):
    bug = marked_line(HERE / "asan_module.c", "THE BUG")
    r = cli("check", "tcp", "--target-cmd", f"{asan_module} {{port}}", "--case", "TCP-STATUS-001",
            "--case", "TCP-TOK-002", "--case", "TCP-NAK-001", "--json", tmp_path / "r.json",
            "--html", tmp_path / "r.html", "--junit", tmp_path / "r.xml")
    assert r.returncode == 1, r.stdout + r.stderr
    site = f"AddressSanitizer: stack-buffer-overflow at asan_module.c:{bug} in count_fields"
    run = json.loads((tmp_path / "r.json").read_text())
    verdicts = {c["id"]: c["verdict"] for c in run["cases"]}
    assert verdicts == {"TCP-STATUS-001": "pass", "TCP-TOK-002": "fail", "TCP-NAK-001": "pass"}
    [death] = run["deaths"]
    assert death["case"] == "TCP-TOK-002" and death["how"] == "crashed" and death["restarted"]
    assert death["report"]["kind"] == "AddressSanitizer"
    assert death["report"]["error"].startswith("stack-buffer-overflow")
    assert (os.path.basename(death["report"]["file"]), death["report"]["line"]) == ("asan_module.c", bug)
    assert "ERROR: AddressSanitizer: stack-buffer-overflow" in death["stderr_tail"]
    assert site in death["text"]
    # the terminal: one line for the case, and the summary names the bug
    summary = r.stdout[r.stdout.index("cause of failure"):]
    assert site in summary and "died x1" in summary, r.stdout
    assert re.search(r"^FAIL +TCP-TOK-002 +MUST +crashed: exit status 1; " + re.escape(site), r.stdout, re.M)
    page = (tmp_path / "r.html").read_text()
    assert f"asan_module.c:{bug}" in page and "stack-buffer-overflow" in page
    assert 'type="target-crashed"' in (tmp_path / "r.xml").read_text()


def test_a_target_that_cannot_be_restarted_skips_the_later_cases_saying_why(tmp_path):
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "tcp", "--port",
                               str(port), "--fault", "null-param-crash", "--state", str(tmp_path)],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert server.stdout.readline().startswith("listening on")
        r = cli("check", "tcp", "--target", f"127.0.0.1:{port}", "--case", "TCP-STATUS-001",
                "--case", "TCP-DOC-003", "--case", "TCP-NAK-001", "--case", "TCP-LEN-002",
                "--restart-wait", "1", "--json", tmp_path / "r.json")
    finally:
        server.kill()
        server.wait()
    assert r.returncode == 1, r.stdout + r.stderr
    run = json.loads((tmp_path / "r.json").read_text())
    cases = {c["id"]: c for c in run["cases"]}
    assert cases["TCP-STATUS-001"]["verdict"] == "pass"
    assert cases["TCP-DOC-003@2024-01-25"]["verdict"] == "fail"
    assert run["deaths"][0]["how"] == "refused" and not run["deaths"][0]["restarted"]
    for later in ("TCP-NAK-001", "TCP-LEN-002"):
        assert cases[later]["verdict"] == "skipped"
        assert cases[later]["detail"] == ("not run: the module refused connections at "
                                          "TCP-DOC-003@2024-01-25 and cannot be restarted: give "
                                          "--target-cmd or --restart-cmd")
    assert "skipped x2: not run: the module refused connections" in r.stdout


def test_restart_cmd_brings_a_target_someone_else_serves_back(tmp_path):
    port = _free_port()
    pids = tmp_path / "pids"
    serve = [sys.executable, "-m", "tetra_conformance", "serve", "tcp", "--port", str(port),
             "--fault", "null-param-crash", "--state", str(tmp_path)]
    starter = tmp_path / "power_cycle.py"    # what a relay or `labgrid-client power cycle` does
    starter.write_text(textwrap.dedent(f"""\
        import subprocess
        p = subprocess.Popen({serve!r}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        open({str(pids)!r}, "a").write("%d\\n" % p.pid)
        """))
    subprocess.run([sys.executable, str(starter)], check=True)
    try:
        _wait_listening(port)
        r = cli("check", "tcp", "--target", f"127.0.0.1:{port}", "--case", "TCP-DOC-003",
                "--case", "TCP-NAK-001", "--restart-cmd", f"{sys.executable} {starter}",
                "--restart-wait", "10", "--json", tmp_path / "r.json")
    finally:
        for pid in pids.read_text().split():
            try:
                os.kill(int(pid), signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert r.returncode == 1, r.stdout + r.stderr
    run = json.loads((tmp_path / "r.json").read_text())
    assert [c["verdict"] for c in run["cases"]] == ["fail", "pass"]
    assert run["deaths"][0]["how"] == "refused" and run["deaths"][0]["restarted"]
    assert len(pids.read_text().split()) == 2


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_listening(port, timeout=10):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"nothing listens on {port}")


# --- a board that reboots -------------------------------------------------------------------

def test_the_reboot_fault_is_silent_for_its_time_then_the_board_is_as_at_power_on():
    clock = ManualClock()
    board = make_board("drive", faults={"reboot-after-garbage"}, now=clock())
    g = serial_grammar(board.grammar.revision, board.profile)
    board.receive(g.encode_request("DB", [1, 1], "drive"), clock())
    assert board.poll(clock()) and board.servo == [True, True]
    board.receive(b"\xff" * 80, clock())                       # an over-long frame: reset
    probe = g.encode_request("AA", [], "drive")
    clock.advance(REBOOT_SILENCE_S - 0.01)
    board.receive(probe, clock())
    assert board.poll(clock()) == b""                          # silent while it resets
    clock.advance(0.02)
    board.receive(probe, clock())
    assert board.poll(clock()) and board.servo == [False, False] and board.mode == "position"


def test_check_records_a_reboot_as_a_reboot_and_the_cases_after_it_pass(tmp_path):
    r = cli("check", "drive", "--fault", "reboot-after-garbage", "--case", "DRV-FRM-001",
            "--case", "DRV-STA", "--json", tmp_path / "r.json")
    assert r.returncode == 1, r.stdout + r.stderr
    run = json.loads((tmp_path / "r.json").read_text())
    [death] = run["deaths"]
    assert death["case"] == "DRV-FRM-001" and death["how"] == "rebooted" and death["recovered"]
    assert "in its power-on state" in death["text"] and death["silent_s"] >= 1.0
    rest = [c for c in run["cases"] if c["id"] != "DRV-FRM-001"]
    assert rest and all(c["verdict"] == "pass" for c in rest), [(c["id"], c["detail"]) for c in rest]
    assert "died x1: rebooted" in r.stdout


def test_the_start_and_restart_options_refuse_what_cannot_work(capsys):
    from tetra_conformance.conformance.cli import main
    wrong = [
        (["check", "tcp", "--target", "127.0.0.1:5100", "--target-cmd", "x {port}"], "give one"),
        (["check", "tcp", "--target-cmd", "x {port}", "--fault", "lenient-len"], "reference target only"),
        (["check", "drive", "--restart-cmd", "relay off-on"], "someone else serves"),
        (["check", "tcp", "--target-cmd", "x {port}", "--restart-cmd", "y"], "starts the program again"),
        (["fuzz", "tcp", "--target-cmd", "x {port}", "--workers", "2"], "do not shard yet"),
        (["check", "tcp", "--target-cmd", "/nonexistent/module {port}"], "cannot run /nonexistent/module"),
    ]
    for argv, says in wrong:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert says in err and "Traceback" not in err, (argv, err)
