"""The harness's own stalls (transport/stall.py): the watchdog's record on an injected clock,
the one rule that says whether a stall leaves a timing judgement in doubt, the bounded retry,
and the real watchdog seeing its process stopped."""
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import given, strategies as st

from tetra_conformance.transport.stall import (AGAIN, EXTEND, STALL_MIN, Watch, could_explain, doubt,
                                                judge_again, judged_again_text, on_this_host,
                                                silence_deadline)


class Clock:
    def __init__(self, now=100.0):
        self.now = now

    def __call__(self):
        return self.now


class Waits:
    """A fake of the kernel's per-thread run-queue waits (ns), by schedstat path."""

    def __init__(self):
        self.ns = {}

    def waited(self, path):
        for key, ns in self.ns.items():
            if key in path:
                return ns
        return None

    def total(self, paths):
        got = [w for w in map(self.waited, paths) if w is not None]
        return sum(got) if got else None


def test_a_stopped_process_is_a_stall_of_the_harness_where_it_overlaps():
    clock = Clock()
    w = Watch(period=0.01, clock=clock, schedstat=False)
    w.tick()                      # due at 100.01
    clock.now = 100.01005
    w.tick()                      # on time (50 us late: timer noise)
    clock.now = 100.30005         # due at 100.02005: 280 ms late
    w.tick()
    assert w.stopped(99.0, 101.0) == pytest.approx(0.28, abs=1e-6)
    assert w.stopped(100.1, 100.2) == pytest.approx(0.1, abs=1e-6)   # the part inside
    assert w.stopped(100.31, 101.0) == 0.0                           # after it: nothing
    assert w.stopped(99.0, 100.01) == 0.0                            # before it: nothing


def test_the_watchdogs_own_wait_for_a_cpu_is_not_a_stop():
    """Late because it waited for a CPU (counted per thread, where it matters), not stopped."""
    clock = Clock()
    w = Watch(period=0.01, clock=clock, schedstat=False)
    w.tick()
    clock.now = 100.06
    w.tick(cpu_wait=0.05)
    assert w.stopped(99.0, 101.0) == 0.0


def test_a_tick_overdue_right_now_counts_before_the_watchdog_has_run():
    """The asker can wake from a stop before the watchdog thread does: the overdue tick counts."""
    clock = Clock()
    w = Watch(period=0.01, clock=clock, schedstat=False)
    w.tick()
    clock.now = 100.21
    assert w.stopped(100.0, 100.21) == pytest.approx(0.2, abs=1e-6)


def test_between_two_marks_our_threads_and_a_watched_target_count_what_they_waited_for_a_cpu():
    clock, waits = Clock(), Waits()
    tid = threading.get_native_id()
    waits.ns = {f"/task/{tid}/": 1_000_000, "/proc/42/": 5_000_000}
    w = Watch(period=0.01, clock=clock, schedstat=waits)
    w._threads_of = lambda pid: [f"/proc/{pid}/task/42/schedstat"]
    w.watch_process(42)
    a = w.mark()
    clock.now = 100.2
    waits.ns = {f"/task/{tid}/": 31_000_000, "/proc/42/": 155_000_000}  # 30 ms and 150 ms
    b = w.mark()
    stall = w.between(a, b)
    assert stall.harness == pytest.approx(0.03) and stall.target == pytest.approx(0.15)
    assert stall.for_silence(local=True) == pytest.approx(0.18)
    assert stall.for_silence(local=False) == pytest.approx(0.15)   # a device elsewhere: its own only
    w.forget_process(42)
    assert w.between(b, w.mark()).target == 0.0


def test_a_silence_is_listened_for_as_long_as_the_host_stalled_the_target_at_most_extend_times():
    clock, waits = Clock(), Waits()
    w = Watch(period=0.01, clock=clock, schedstat=waits)
    w._threads_of = lambda pid: ["/proc/42/task/42/schedstat"]
    waits.ns = {"/proc/42/": 0}
    w.watch_process(42)
    written = w.mark()
    clock.now, waits.ns = 100.3, {"/proc/42/": 120_000_000}   # 120 ms of the 300 stalled
    assert silence_deadline(w, written, 0.3, local=True) == pytest.approx(100.42)
    waits.ns = {"/proc/42/": 10 * 10 ** 9}
    assert silence_deadline(w, written, 0.3, local=True) == pytest.approx(100.0 + 0.3 * EXTEND)
    waits.ns = {"/proc/42/": 10_000_000}                       # 10 ms: noise, no longer
    assert silence_deadline(w, written, 0.3, local=True) == pytest.approx(100.3)


def test_old_stops_are_forgotten():
    clock = Clock()
    w = Watch(period=0.01, clock=clock, keep=10.0, schedstat=False)
    w.note(100.0, 100.5)
    w.note(200.0, 200.4)
    assert w.stopped(0, 1000) == pytest.approx(0.4)
    assert len(w._spans) == 1


@given(st.floats(0, 2), st.floats(0.001, 2), st.floats(0.001, 2))
def test_a_stall_explains_a_value_only_if_the_value_less_the_stall_is_within_the_limit(stall, measured, limit):
    assert could_explain(stall, measured, limit) == (stall >= STALL_MIN and measured - stall <= limit)
    # a silence over a window: in doubt only if the stall left the target less than the limit
    assert could_explain(stall, measured, limit, silence=True) == (stall >= STALL_MIN and measured - stall < limit)
    # whatever the stall, a value over the limit by more than the stall stays a failure
    if measured > limit + stall:
        assert not could_explain(stall, measured, limit) and doubt(stall, measured=(measured, limit)) == 0.0


def test_the_issue_figures():
    assert doubt(0.18, measured=(0.251, 0.100)) == 0.18      # a 251 ms answer while stalled 180 ms
    assert doubt(0.03, measured=(0.151, 0.100)) == 0.0       # late by 51 ms, stalled 30: late
    assert doubt(0.25, silence=(0.300, 0.100)) == 0.25       # 300 ms of silence, 250 of them stalled
    assert doubt(0.10, silence=(0.300, 0.100)) == 0.0        # 200 ms of quiet host: a silence
    assert doubt(0.01, measured=(0.101, 0.100)) == 0.0       # under STALL_MIN: noise explains nothing
    assert judged_again_text([0.18]) == "judged again: the host stalled 180 ms while waiting"


def test_judging_again_is_bounded_and_stops_at_sound_evidence():
    tries = iter([0.2, 0.3, 0.0, 0.4])
    result, stalls, settled = judge_again(lambda: next(tries), lambda s: s)
    assert (result, stalls, settled) == (0.0, [0.2, 0.3], True)
    calls = []
    result, stalls, settled = judge_again(lambda: calls.append(1) or 0.5, lambda s: s)
    assert len(calls) == 1 + AGAIN and not settled and stalls == [0.5] * (1 + AGAIN)


CHILD = """
import sys, time
from tetra_conformance.transport.stall import monitor
w = monitor()
stat = f"/proc/self/task/{w._thread.native_id}/schedstat"
def waited():   # the watchdog thread's own waits for a CPU so far, s (0 where not Linux)
    try:
        return int(open(stat).read().split()[1]) / 1e9
    except OSError:
        return 0.0
t0, before = time.monotonic(), waited()
print("ready", flush=True)
sys.stdin.readline()
t1 = time.monotonic()
print(w.stopped(t0, t1), waited() - before, t1 - t0, flush=True)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP")
def test_the_watchdog_sees_its_process_stopped():
    """A real process, stopped for 300 ms by SIGSTOP (as a loaded or paused host stops it): its
    watchdog counts at least that much lost; the stop is known to be at least 300 ms long.
    On a busy host part of it is the watchdog thread's own wait for a CPU once continued, which
    a tick does not count as a stop (a CPU wait is counted per thread, where it delays a read):
    stop and that wait together cover the 300 ms."""
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        os.kill(child.pid, signal.SIGSTOP)
        time.sleep(0.3)
        os.kill(child.pid, signal.SIGCONT)
        child.stdin.write("\n")
        child.stdin.flush()
        lost, own_wait, span = map(float, child.stdout.readline().split())
    finally:
        child.kill()
        child.wait()
    assert 0.3 - 0.011 <= lost + own_wait   # (its 10 ms tick may have been just due at the stop)
    assert lost <= span


def test_where_a_target_runs():
    for where in ("/dev/pts/3", "loop://", "socket://127.0.0.1:7000", "127.0.0.1", "::1", "localhost"):
        assert on_this_host(where), where
    for where in ("/dev/ttyUSB0", "rfc2217://10.0.0.5:4000", "192.168.0.10", "robot.local"):
        assert not on_this_host(where), where


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_process_serving_a_pty_or_a_loopback_port_is_found():
    from tetra_conformance.transport.peers import port_owner, pty_owner
    board = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "drive", "--pty"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    module = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "tcp", "--port", "0"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        path = board.stdout.readline().strip()
        port = int(module.stdout.readline().strip().rsplit(":", 1)[1])
        assert pty_owner(path) == board.pid and port_owner(port) == module.pid
        master, slave = os.openpty()
        try:
            assert pty_owner(os.ttyname(slave)) is None   # ours: our own stalls already count
        finally:
            os.close(master), os.close(slave)
    finally:
        for p in (board, module):
            p.kill()
            p.wait()


class DropProxy:
    """A TCP proxy on 127.0.0.1 in front of our module that drops the requests `drop(connection
    number, request number)` names (and calls `on_drop` as it drops one): a module that does not
    answer, on real sockets."""

    def __init__(self, upstream, drop, on_drop=lambda: None):
        import socket
        self.upstream, self.drop, self.on_drop = upstream, drop, on_drop
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.connections = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        import socket
        while True:
            try:
                client, _ = self.sock.accept()
            except OSError:
                return
            n, self.connections = self.connections, self.connections + 1
            up = socket.create_connection(self.upstream)
            threading.Thread(target=self._pump, args=(client, up, n), daemon=True).start()
            threading.Thread(target=self._pump, args=(up, client, None), daemon=True).start()

    def _pump(self, src, dst, n):
        i = 0
        try:
            while data := src.recv(65536):
                if n is not None and self.drop(n, i):
                    self.on_drop()
                else:
                    dst.sendall(data)
                i += 1
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.close()
            except OSError:
                pass

    def close(self):
        self.sock.close()


def _supervised_module(tmp_path, drop, on_drop=lambda: None):
    from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
    from tetra_conformance.transport.supervisor import Probe, Supervisor
    _, (host, port), stop = start_tcp_thread(state_dir=str(tmp_path), quiet=True)
    proxy = DropProxy((host, port), drop, on_drop)
    probe = Probe.for_board("tcp")
    probe.timeout = 0.3   # (the module answers in ms; the default allows 2 s)
    sup = Supervisor("tcp", probe, target=f"127.0.0.1:{proxy.port}")
    sup.start()
    return sup, proxy, stop


def test_the_supervisor_asks_again_a_probe_unanswered_while_the_host_stalled(tmp_path):
    """transport.supervisor judges a target gone only on sound evidence: a probe left unanswered
    while this host stalled (here: 250 ms noted on the process's watch as the request is dropped)
    is asked again on the same link; no death. The same link silent on every try, host stalled
    or not, is still a death (stopped until reopened: a new connection is answered)."""
    from tetra_conformance.transport import TcpStream
    from tetra_conformance.transport.stall import monitor

    def stalled():
        now = time.monotonic()
        monitor().note(now, now + 0.25)
    sup, proxy, stop = _supervised_module(tmp_path, lambda conn, req: (conn, req) == (0, 0), stalled)
    stream = TcpStream("127.0.0.1", proxy.port)
    try:
        assert sup.diagnose(stream) is None
        assert proxy.connections == 1   # asked again on its link, not reopened
    finally:
        stream.close(), proxy.close(), stop()

    sup, proxy, stop = _supervised_module(tmp_path / "2", lambda conn, req: conn == 0)
    stream = TcpStream("127.0.0.1", proxy.port)
    try:
        death = sup.diagnose(stream)
        assert death is not None and death.how == "stopped-until-reopened", death
    finally:
        stream.close(), proxy.close(), stop()


def test_the_kernels_tty_workers_waits_for_a_cpu_count_as_the_hosts_stall(tmp_path):
    """A pty's bytes go through a kernel worker (kworker/u*), which waits for a CPU like any
    thread: measured holding an answer back 84 ms while neither reader nor board was runnable.
    Its waits count (other kernel threads' do not), in silences too, for a device elsewhere."""
    from tetra_conformance.transport.stall import TtyWorkers
    proc = tmp_path
    (proc / "2" / "task" / "2").mkdir(parents=True)
    (proc / "2" / "task" / "2" / "children").write_text("51 60 61 62 ")
    for pid, name in ((51, "kworker/u8:3-events_unbound"), (60, "ksoftirqd/0"), (61, "kworker/u8:4"),
                      (62, "kworker/u8:5-writeback")):
        (proc / str(pid)).mkdir()
        (proc / str(pid) / "comm").write_text(name + "\n")
    clock, waits = Clock(), Waits()
    waits.ns = {"/51/": 0, "/60/": 0, "/61/": 5_000_000, "/62/": 0}
    w = Watch(period=0.01, clock=clock, schedstat=waits)
    w.watch_tty(TtyWorkers(waits, proc=str(proc)))
    a = w.mark()
    clock.now = 100.3
    waits.ns = {"/51/": 84_000_000, "/60/": 900_000_000, "/61/": 15_000_000, "/62/": 4_000_000}
    stall = w.between(a, w.mark())   # the two that waited most: a request's worker, its answer's
    assert stall.kernel == pytest.approx(0.094) and stall.harness == 0.0 and stall.target == 0.0
    assert stall.total == pytest.approx(0.094)
    assert stall.for_silence(local=False) == pytest.approx(0.094)   # the answer sat in this host's tty layer
    assert doubt(stall.total, measured=(0.163, 0.100)) == pytest.approx(0.094)   # a 163 ms answer


def test_only_a_link_through_a_tty_watches_the_kernels_workers():
    from tetra_conformance.transport.stall import through_a_tty
    assert through_a_tty("/dev/pts/3") and through_a_tty("/dev/ttyUSB0") and through_a_tty("COM3")
    assert not through_a_tty("socket://10.0.0.2:4001") and not through_a_tty("loop://")
    assert not through_a_tty("rfc2217://localhost:2217")


def test_the_tty_canary_counts_how_long_the_tty_layer_held_its_byte_and_one_still_on_its_way():
    """The layer every tty's bytes go through can hold them with no thread of ours (nor its
    workers) waiting for a CPU: measured, a request sat there a whole second. A byte of the
    canary's own that came late is a stop; one not come yet counts up to now."""
    from tetra_conformance.transport.stall import TtyCanary
    clock = Clock()
    c = TtyCanary(clock)
    c.note(100.0, 100.3, 0.3)
    assert c.stopped(99.0, 101.0) == pytest.approx(0.3)
    assert c.stopped(100.2, 100.5) == pytest.approx(0.1)   # the part inside
    assert c.stopped(100.4, 101.0) == 0.0
    clock.now, c.sent_at = 101.5, 101.0                    # written 500 ms ago, not come yet
    assert c.stopped(101.2, 101.5) == pytest.approx(0.3)
    clock.now = 101.001                                    # 1 ms: the layer's usual pace
    assert c.stopped(100.9, 101.001) == 0.0


def test_the_tty_canary_runs_in_a_started_watch_and_sees_no_stop_on_a_quiet_host():
    """(The real thing: a pty of its own; on a busy host small stops are fine, none of a second.)"""
    w = Watch().start()
    w.watch_tty()
    assert w._canary is not None
    a = w.mark()
    time.sleep(0.3)
    assert w.between(a, w.mark()).kernel < 1.0
    assert w._canary.sent_at is None or time.monotonic() - w._canary.sent_at < 1.0


def test_a_tty_worker_that_ended_leaves_no_descriptor_open(tmp_path):
    """The kernel starts and ends its workers all the time: a campaign of days must not keep a
    descriptor for each one that ended (it did, until EMFILE)."""
    from tetra_conformance.transport.stall import Schedstat, TtyWorkers
    (tmp_path / "2" / "task" / "2").mkdir(parents=True)
    clock, stat = Clock(), Schedstat()
    workers = TtyWorkers(stat, proc=str(tmp_path), clock=clock, every=1.0)
    for generation in range(50):
        pid = 1000 + generation
        (tmp_path / str(pid)).mkdir()
        (tmp_path / str(pid) / "comm").write_text("kworker/u8:1\n")
        (tmp_path / str(pid) / "schedstat").write_text("1 2 3\n")
        (tmp_path / "2" / "task" / "2" / "children").write_text(f"{pid} ")
        clock.now += 1.0
        assert workers.waits() == ((pid, 2),)
    assert len(stat._fds) == 1   # only the live worker's
