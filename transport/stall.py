"""The harness's own stalls: how long this host kept us (and a target we share it with) from
running while we waited, so that a timing judgement such a stall could explain is judged again
instead of being blamed on the target.

Two measures, taken between two `mark()`s around what is judged (an exchange, its first byte):

- the time the thread that waits for the answer, and the target when it shares this host (our
  board or module served by a thread of this process, or a process on this host: the holder of
  the pty's master side, the owner of a loopback port, transport/peers.py), waited for a CPU.
  Linux counts it per thread (`/proc/.../schedstat`: time runnable but not running), so it is
  exact and counts only what wanted to run, on the answer's way;
- on a serial line of this host (a pty, a USB adapter), the kernel's own workers that carry
  its bytes: the tty layer hands every piece written to a kernel thread of the unbound
  workqueue (`kworker/u*`), which waits for a CPU like any thread. Measured under two CPU
  burners it held an answer back 84 ms while neither our reader nor our board was runnable,
  so the first two measures saw nothing (`bench/stall_paths.py` splits an answer's time);
- a watchdog thread, ticking every PERIOD on the monotonic clock, notes how late each tick ran
  *beyond its own wait for a CPU*: time the whole process was stopped (SIGSTOP, a paused
  machine), or a thread of ours held the GIL. A judgement counts the longest such stop it
  overlaps (elsewhere than Linux, the whole lateness: the only measure there is).

    watch = monitor()                       # the process's one watch (started on first use)
    m0 = watch.mark(); ...; m1 = watch.mark()
    stall = watch.between(m0, m1)           # Stall(harness=s, target=s)
    could_explain(stall.total, 0.251, 0.100)    # a 251 ms answer, 100 ms allowed: in doubt?

`could_explain` is the one rule for whether a stall leaves a timing judgement in doubt,
`judge_again` the one bounded retry, and `silence_deadline` how far a silence is listened for:
spec still gives every verdict, the stall decides only whether the evidence was good enough.
"""
from __future__ import annotations

import bisect
import os
import threading
import time
from typing import Callable, NamedTuple

PERIOD = 0.01      # s between watchdog ticks: well under the shortest limit judged (50 ms)
FLOOR = 0.002      # a stop shorter than this is timer noise
STALL_MIN = 0.02   # a stall shorter than this explains no verdict (scheduler noise on a busy host)
AGAIN = 2          # a judgement in doubt is made again at most this many more times
KEEP_S = 900.0     # stops are remembered this long (a judgement asks about its own window)
# A silence is judged over a window this much longer than the profile's limit (a late answer is
# then seen as late, not as none), and over time the host let the target run: the window grows
# by what the host stalled the target meanwhile, up to EXTEND times its length in all.
SLACK = 0.2
EXTEND = 4.0
LINUX_SCHEDSTAT = os.path.exists("/proc/thread-self/schedstat")


class Stall(NamedTuple):
    harness: float = 0.0  # s this process could not run (its threads waited for a CPU, or it was stopped)
    target: float = 0.0   # s a target process on this host waited for a CPU
    kernel: float = 0.0   # s the kernel's workers carrying a tty's bytes on this host waited for one

    @property
    def total(self) -> float:
        return self.harness + self.target + self.kernel

    def for_silence(self, local: bool) -> float:
        """What may have kept the target from answering: all of it for a target on this host;
        elsewhere its own process's waits for a CPU and the tty layer's on this host (bytes it
        holds are not readable yet), not the harness's (it reads late what came while it
        stalled: a late answer, not a missing one)."""
        return self.total if local else self.target + self.kernel


class Mark(NamedTuple):
    t: float            # monotonic s
    reader: tuple = ()  # ((thread id, ns it has waited for a CPU),): the thread that marks
    peers: tuple = ()   # ((thread or process id, ns waited), ...): the watched target's
    kernel: tuple = ()  # ((kernel thread id, ns waited), ...): the tty layer's workers


def could_explain(stall: float, measured: float, limit: float, silence: bool = False) -> bool:
    """Could a stall of `stall` s have made this timing judgement fail?

    A value measured too long (`measured` > `limit`: a late first byte, a gap inside an
    answer): the stall may have stretched it, so in doubt when it would be within the limit
    without the stall. A silence over a window of `measured` s (no answer, a new connection
    not answered): the target may have had less than `limit` s to answer."""
    if stall < STALL_MIN:
        return False
    if silence:
        return measured - stall < limit
    return measured - stall <= limit


def doubt(stall: float, *, measured: tuple | None = None, silence: tuple | None = None) -> float:
    """The stall (s) that leaves one timing judgement in doubt, or 0.0 when it is sound.
    measured: (value, limit) of a value judged too long (spec's timing errors carry it);
    silence: (window listened, limit) of a judged silence."""
    if measured is not None:
        return stall if could_explain(stall, *measured) else 0.0
    if silence is not None:
        return stall if could_explain(stall, *silence, silence=True) else 0.0
    return 0.0


def judge_again(attempt: Callable, in_doubt: Callable, again: int = AGAIN):
    """Run `attempt()` until its result is not in doubt, at most 1 + `again` times.
    `in_doubt(result)` -> the stall (s) that leaves it in doubt, or 0 / None.
    -> (last result, [the stall of each try in doubt], settled: False when every try was)."""
    stalls = []
    result = None
    for _ in range(1 + again):
        result = attempt()
        stall = in_doubt(result)
        if not stall:
            return result, stalls, True
        stalls.append(stall)
    return result, stalls, False


def judged_again_text(stalls) -> str:
    """'judged again: the host stalled 180 ms while waiting' (one figure per try in doubt)."""
    return "judged again: the host stalled " + ", then ".join(f"{s * 1e3:.0f} ms" for s in stalls) + \
        " while waiting"


def silence_deadline(watch: "Watch", written: Mark, window: float, local: bool) -> float:
    """When to stop listening for an answer that has not come, `window` s after `written`:
    later by what the host stalled the target since (so the target had the window of time
    to answer), at most EXTEND x `window` after `written`."""
    lost = watch.between(written, watch.mark()).for_silence(local) if window > 0 else 0.0
    return written.t + window + min(lost if lost >= STALL_MIN else 0.0, (EXTEND - 1) * window)


def on_this_host(where: str) -> bool:
    """Does a target at `where` (a serial device or pyserial URL, or a TCP host) share this
    host's CPUs? A pseudo-terminal, loop:// or a loopback address does; a real port or another
    machine does not."""
    w = where.strip()
    if w.startswith("loop://"):
        return True
    if "://" in w:   # socket://host:port, rfc2217://host:port
        return _loopback(w.split("://", 1)[1].partition("/")[0].rsplit(":", 1)[0])
    if w.startswith("/") or os.path.exists(w):
        return os.path.realpath(w).startswith("/dev/pts/")
    return _loopback(w)


def through_a_tty(where: str) -> bool:
    """Do a serial target's bytes pass through this host's tty layer (a device path: a pty, a
    USB adapter), rather than a socket (socket://, rfc2217://) or pyserial's loop://?"""
    return "://" not in where.strip()


def _loopback(host: str) -> bool:
    import ipaddress
    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Schedstat:
    """ns threads have waited on a run queue (Linux: field 2 of /proc/.../schedstat), read
    with one pread per thread on a descriptor kept open."""

    def __init__(self):
        self._fds: dict[str, int] = {}

    def waited(self, path) -> int | None:
        fd = self._fds.get(path)
        try:
            if fd is None:
                fd = self._fds[path] = os.open(path, os.O_RDONLY)
            return int(os.pread(fd, 128, 0).split()[1])
        except (OSError, IndexError, ValueError):
            fd = self._fds.pop(path, None)   # a thread that ended
            if fd is not None:
                os.close(fd)
            return None

    def total(self, paths) -> int | None:
        got = [w for w in map(self.waited, paths) if w is not None]
        return sum(got) if got else None

    def forget(self, path) -> None:
        """Close the descriptor kept for `path` (a thread no longer watched)."""
        fd = self._fds.pop(path, None)
        if fd is not None:
            os.close(fd)


CANARY_PERIOD = 0.05   # s between the tty canary's bytes: it sees a layer that holds bytes (100 ms
                       # and more); shorter delays are its workers' waits (TtyWorkers). Seldom, as
                       # every look takes the GIL from the threads on the answer's way.
HOPS = 2          # tty workers on an exchange's way: one for the request, one for the answer
REFRESH_S = 1.0   # s between two looks for the kernel's tty workers (it starts and ends them)
TTY_WORKER = "kworker/u"   # the unbound workqueue's workers: the tty layer's flip-buffer work runs there


class TtyWorkers:
    """The kernel threads that carry a tty's bytes (the unbound workqueue's workers): kthreadd's
    children whose name says so (each name read once), looked for again every REFRESH_S (the
    kernel starts and ends them as work comes; one started meanwhile is the canary's to see)."""

    def __init__(self, schedstat, proc="/proc", clock=time.monotonic, every: float = REFRESH_S):
        self.schedstat, self.proc, self.clock, self.every = schedstat, proc, clock, every
        self._is_worker: dict[str, bool] = {}
        self._workers: list[str] = []
        self._listed = None

    def waits(self) -> tuple:
        now = self.clock()
        if self._listed is None or now - self._listed >= self.every:
            self._listed = now
            before, self._workers = self._workers, self._list()
            for pid in set(before).difference(self._workers):   # ended: its descriptor goes too
                forget = getattr(self.schedstat, "forget", None)
                if forget is not None:
                    forget(f"{self.proc}/{pid}/schedstat")
        got = []
        for pid in self._workers:
            w = self.schedstat.waited(f"{self.proc}/{pid}/schedstat")
            if w is not None:
                got.append((int(pid), w))
        return tuple(got)

    def _list(self) -> list[str]:
        try:   # every kernel thread: kthreadd (pid 2) starts them all
            with open(f"{self.proc}/2/task/2/children", "rb") as f:
                pids = list(map(bytes.decode, f.read().split()))
        except OSError:
            return []
        known = self._is_worker
        for pid in pids:
            if pid not in known:
                try:
                    with open(f"{self.proc}/{pid}/comm") as f:
                        known[pid] = f.read().startswith(TTY_WORKER)
                except OSError:
                    continue
        if len(known) > 4 * len(pids) + 64:   # (ended threads' names: forget them)
            live = set(pids)
            self._is_worker = known = {p: v for p, v in known.items() if p in live}
        return [p for p in pids if known.get(p)]


class Watch:
    """Stops as spans (start, end, seconds), kept in order of their end; marks read the
    kernel's run-queue waits."""

    def __init__(self, period: float = PERIOD, clock=time.monotonic, floor: float = FLOOR,
                 keep: float = KEEP_S, schedstat=None):
        """schedstat: what reads threads' waits for a CPU (a Schedstat; tests give their own),
        None for the kernel's where it has them, False for none."""
        self.period, self.clock, self.floor, self.keep = period, clock, floor, keep
        if schedstat is None:
            schedstat = Schedstat() if LINUX_SCHEDSTAT else False
        self.schedstat = schedstat
        self._watchdog_stat = Schedstat() if schedstat else None   # (its own, in its thread)
        self._ends: list[float] = []
        self._spans: list[tuple] = []
        self._lock = threading.Lock()
        self._pids: dict[int, list] = {}     # watched process -> its threads' schedstat paths
        self._started: dict[int, int] = {}   # watched process -> when it started (pid reuse)
        self._peers: dict[tuple, int | None] = {}  # (where, port) -> the process serving it
        self._due = None
        self._tick_wait = None               # the watchdog's own run-queue wait at its last tick
        self._thread = None
        self._tty_workers = None             # TtyWorkers, once a link reads a tty (watch_tty)
        self._canary = None                  # TtyCanary, likewise (in a started watch)

    # --- the watchdog -------------------------------------------------------------------------

    def note(self, start: float, end: float, seconds: float | None = None) -> None:
        """A stop: `seconds` (default: all of it) lost inside [start, end] (tests inject them)."""
        with self._lock:
            i = bisect.bisect_right(self._ends, end)
            self._ends.insert(i, end)
            self._spans.insert(i, (start, end, end - start if seconds is None else seconds))
            if self._ends[0] < end - self.keep:
                cut = bisect.bisect_left(self._ends, end - self.keep)
                del self._ends[:cut], self._spans[:cut]

    def tick(self, cpu_wait: float = 0.0) -> None:
        """One look: how late this tick ran beyond `cpu_wait`, the watchdog's own wait for a
        CPU since the last tick (that wait is counted where it matters, per thread)."""
        now = self.clock()
        if self._due is not None:
            stopped = now - self._due - cpu_wait
            if stopped > self.floor:
                self.note(now - stopped, now)
        self._due = now + self.period

    def _own_cpu_wait(self) -> float:
        if not self._watchdog_stat:
            return 0.0
        w = self._watchdog_stat.waited("/proc/thread-self/schedstat")
        before, self._tick_wait = self._tick_wait, w
        return (w - before) / 1e9 if w is not None and before is not None else 0.0

    def start(self) -> "Watch":
        if self._thread is None:
            self.tick()
            self._thread = threading.Thread(target=self._loop, name="stall-watch", daemon=True)
            self._thread.start()
        return self

    def _loop(self):
        self._own_cpu_wait()
        while True:
            time.sleep(max(0.0, self._due - self.clock()))
            self.tick(self._own_cpu_wait())

    # --- what is watched ------------------------------------------------------------------------

    def watch_process(self, pid: int) -> None:
        """A target on this host: its threads' waits for a CPU count as the host's stalls."""
        from .peers import started
        self._started[pid] = started(pid)
        self._pids[pid] = self._threads_of(pid)

    def forget_process(self, pid: int) -> None:
        self._pids.pop(pid, None)
        self._started.pop(pid, None)

    def _same_process(self, pid) -> bool:
        from .peers import started
        return pid < 0 or (self._started.get(pid) is not None and started(pid) == self._started[pid])

    def watch_thread(self, native_id: int) -> None:
        """A target served by a thread of this process (our reference board or module)."""
        self._pids[-native_id] = [f"/proc/self/task/{native_id}/schedstat"]

    def forget_thread(self, native_id: int) -> None:
        self._pids.pop(-native_id, None)

    def watch_tty(self, workers=None) -> None:
        """A link of this process reads a tty of this host (a pty, a USB serial adapter): the
        kernel's workers that carry its bytes count as the host's stalls from now on.
        workers: what reads their waits (tests give their own)."""
        if self._tty_workers is None and (workers is not None or self.schedstat):
            self._tty_workers = workers or TtyWorkers(self.schedstat)
        if self._canary is None and self._thread is not None:   # (a watch of tests' is not started)
            try:
                self._canary = TtyCanary(self.clock, floor=self.floor, keep=self.keep,
                                         process_stopped=self.stopped).start()
            except OSError:   # no pty to time the layer with: the workers' waits still count
                pass

    def watch_peer(self, where: str, port: int | None = None) -> int | None:
        """Watch the process on this host that serves a target, if there is one: the holder of
        a pty's master side, the owner of a loopback port (`where` a host, with `port`; or a
        socket:// URL). A device elsewhere has none. -> its pid, or None. Looked up once per
        target (transport/peers.py reads /proc) and watched while it lives."""
        from .peers import port_owner, pty_owner
        key = (where, port)
        cached = self._peers.get(key)
        if cached is None or cached not in self._pids:   # (a pty or a port is used again later)
            pid = None
            if self.schedstat:   # (where /proc tells who serves it)
                if port is None and "://" in where:
                    host, _, p = where.split("://", 1)[1].partition("/")[0].rpartition(":")
                    where, port = host, int(p) if p.isdigit() else None
                if port is not None:
                    pid = port_owner(port) if _loopback(where) else None
                else:
                    pid = pty_owner(where)
            self._peers[key] = pid
        pid = self._peers[key]
        if pid is not None and pid not in self._pids:
            self.watch_process(pid)
        return pid

    @staticmethod
    def _threads_of(pid):
        if pid < 0:   # a thread of ours (watch_thread)
            return [f"/proc/self/task/{-pid}/schedstat"]
        try:
            return [f"/proc/{pid}/task/{t}/schedstat" for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            return []

    # --- asking -------------------------------------------------------------------------------

    def mark(self) -> Mark:
        """Now, and what the calling thread (the one that waits for the answer) and the
        watched target (its process, or its thread here) have waited for a CPU so far. Other
        threads of ours (a progress bar's) are not on the way of an answer: not counted."""
        now = self.clock()
        stat = self.schedstat
        if not stat:
            return Mark(now)
        me = threading.get_native_id()
        w = stat.waited(f"/proc/self/task/{me}/schedstat")
        reader = ((me, w),) if w is not None else ()
        peers = []
        for pid, paths in list(self._pids.items()):
            waited = stat.total(paths)
            if waited is None:   # its threads changed, or it ended (and its pid may be another's)
                paths = self._threads_of(pid) if self._same_process(pid) else []
                self._pids[pid] = paths
                waited = stat.total(paths)
                if waited is None:
                    self.forget_process(pid)
                    continue
            peers.append((pid, waited))
        kernel = self._tty_workers.waits() if self._tty_workers is not None else ()
        return Mark(now, reader, tuple(peers), kernel)

    def between(self, a: Mark, b: Mark) -> Stall:
        """The stall between two marks: the reader's waits for a CPU plus the longest stop of
        the whole process overlapping [a, b]; the watched target's waits for a CPU; the tty
        layer's workers' (each counted over what both marks saw of it)."""
        def waited(x, y, most=None):
            before = dict(x)
            each = sorted((ns - before[k] for k, ns in y if k in before), reverse=True)
            return max(0, sum(each[:most])) / 1e9
        # the tty layer: what its workers waited for a CPU, or how long it held a byte of its
        # own (the canary), the larger: each sees delays the other misses, and the two may be
        # one delay seen twice
        # (of the workers, the two that waited most: a request and its answer, one worker each;
        # the others carried other work meanwhile)
        tty = max(waited(a.kernel, b.kernel, HOPS), self._canary.stopped(a.t, b.t) if self._canary else 0.0)
        return Stall(waited(a.reader, b.reader) + self.stopped(a.t, b.t), waited(a.peers, b.peers), tty)

    def stopped(self, t0: float, t1: float) -> float:
        """The longest stop of the whole process overlapping [t0, t1] (its overlapping part).
        A tick that is overdue right now counts too: the asker may have woken from a stop
        before the watchdog thread has."""
        with self._lock:
            spans = self._spans[bisect.bisect_left(self._ends, t0):]
        if self._due is not None:
            now = self.clock()
            if now - self._due > self.floor:
                spans.append((self._due, now, now - self._due))
        return _longest(spans, t0, t1)


def _longest(spans, t0, t1) -> float:
    """The longest of (start, end, seconds lost) spans overlapping [t0, t1] (its part inside)."""
    longest = 0.0
    for start, end, seconds in spans:
        if start >= t1:
            continue
        width = end - start
        overlap = min(end, t1) - max(start, t0)
        if overlap > 0:
            longest = max(longest, seconds * overlap / width if width > 0 else seconds)
    return longest


class TtyCanary:
    """Times this host's tty layer itself: one byte into a pty of its own, read at the other
    end, every CANARY_PERIOD. How much later than its own wait for a CPU each byte came is a
    stop of the layer every tty's bytes go through (its kernel workers not runnable for lack of a CPU,
    not started yet, or busy): measured under load, a request sat there a whole second while
    no thread counted above waited for a CPU. A byte still on its way counts up to now."""

    def __init__(self, clock=time.monotonic, period: float = CANARY_PERIOD, floor: float = FLOOR,
                 keep: float = KEEP_S, process_stopped=lambda t0, t1: 0.0):
        """process_stopped(t0, t1): the whole process's stop meanwhile (Watch.stopped), which
        is the process's, not the tty layer's (a SIGSTOP stops the canary too)."""
        self.clock, self.period, self.floor, self.keep = clock, period, floor, keep
        self.process_stopped = process_stopped
        self._ends: list[float] = []
        self._spans: list[tuple] = []
        self._lock = threading.Lock()
        self.sent_at = None   # when the byte on its way was written
        self._stat = Schedstat() if LINUX_SCHEDSTAT else None

    def note(self, start: float, end: float, seconds: float) -> None:
        with self._lock:
            self._ends.append(end)
            self._spans.append((start, end, seconds))
            if self._ends[0] < end - self.keep:
                cut = bisect.bisect_left(self._ends, end - self.keep)
                del self._ends[:cut], self._spans[:cut]

    def stopped(self, t0: float, t1: float) -> float:
        with self._lock:
            spans = self._spans[bisect.bisect_left(self._ends, t0):]
        sent = self.sent_at
        if sent is not None:
            now = self.clock()
            if now - sent > self.floor:
                spans.append((sent, now, now - sent))
        return _longest(spans, t0, t1)

    def start(self) -> "TtyCanary":
        import tty
        master, slave = os.openpty()
        tty.setraw(slave)   # (a byte is handed on as it comes, not at the end of a line)
        threading.Thread(target=self._loop, args=(master, slave), name="stall-tty", daemon=True).start()
        return self

    def _own_wait(self):
        w = self._stat.waited("/proc/thread-self/schedstat") if self._stat else None
        return w / 1e9 if w is not None else 0.0

    def _loop(self, master, slave):
        import select
        while True:
            waited = self._own_wait()
            self.sent_at = sent = self.clock()
            os.write(master, b"\0")
            while not select.select([slave], [], [], 1.0)[0]:
                pass
            os.read(slave, 64)
            came = self.clock()
            self.sent_at = None
            late = came - sent - (self._own_wait() - waited) - self.process_stopped(sent, came)
            if late > self.floor:
                self.note(sent, came, late)
            time.sleep(self.period)


_watch: Watch | None = None
_watch_pid = None
_start_lock = threading.Lock()


def monitor() -> Watch:
    """This process's watch, started on first use (and again in a forked child)."""
    global _watch, _watch_pid
    if _watch is None or _watch_pid != os.getpid():
        with _start_lock:
            if _watch is None or _watch_pid != os.getpid():
                _watch, _watch_pid = Watch().start(), os.getpid()
    return _watch
