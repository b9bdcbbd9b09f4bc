"""asyncio server for the reference TCP/IP module: many clients, one robot (tcp_robot.py).

A request ends at its ',XX': one read may hold part of a request or several, and both work.
A request that never ends (a wrong end marker) is closed out and answered NAK, as the vendor's
server does (§8), after `partial_timeout` of quiet: longer than a client's pause inside one
request, shorter than its request timeout. (Closing out by LEN instead would depend on where
the reads fall: `DS,1,1,STATUS,XX` would be NAKed twice or once.)
Safety: a request longer than `max_request_len`, or a client silent for `idle_timeout` seconds,
is dropped without harming the others. Faults that are about the transport (split answers, one
read taken as one request, the vendor's 16-token table, its accept loop, crashes) live here;
the rest live in the robot.
"""
from __future__ import annotations

import asyncio
import ctypes
import faulthandler
import signal
import sys
import time

from tetra_conformance.spec import default_profile
from tetra_conformance.spec.tcp_module import NAK
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpOverflow

from .faults import ending_the_process
from .tcp_robot import TcpRobot

VENDOR_TOKENS, VENDOR_TOKEN_LEN = 16, 15  # the vendor's table: 16 tokens of 16 bytes (§8)
LEAK_LIMIT = 1000    # connections a server that never closes a socket survives (its fd limit)
VENDOR_READ = 4096   # the vendor's read buffer


class TcpServer:
    def __init__(self, robot: TcpRobot, max_request_len=4096, idle_timeout=300.0,
                 clock=time.monotonic, observer=None, partial_timeout=0.5, real_crashes=False):
        self.robot = robot
        self.max_request_len = max_request_len
        self.idle_timeout = idle_timeout
        self.partial_timeout = partial_timeout
        self.clock = clock
        self.observer = observer
        self.faults = robot.faults
        self.clients = 0
        self.accepted = 0
        self.dead = False
        # serve (a process of its own): a crash fault crashes it for real, by SIGSEGV; in a
        # thread of someone else's process it closes every socket instead
        self.real_crashes = real_crashes
        self._writers: set = set()
        self._leaked: list = []
        self._sleepers: set = set()
        self._accept_lock = None
        self.server = None

    async def start(self, host="127.0.0.1", port=5100):
        # a deep backlog: a client may open many connections faster than they are served
        self.server = await asyncio.start_server(self._client, host, port, backlog=2048)
        sock = self.server.sockets[0].getsockname()
        return sock[0], sock[1]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        if "accept-sleep" in self.faults:  # the vendor's accept loop sleeps a second each time
            self._accept_lock = self._accept_lock or asyncio.Lock()
            me = asyncio.current_task()
            self._sleepers.add(me)
            try:
                async with self._accept_lock:
                    await asyncio.sleep(1.0)
            except asyncio.CancelledError:   # the server stops: a queue of sleepers goes with it
                writer.close()
                return
            finally:
                self._sleepers.discard(me)
        self.accepted += 1
        if "leak-connections" in self.faults and self.accepted > LEAK_LIMIT:
            # out of file descriptors: the kernel completed the handshake, nobody reads
            self._leaked.append(writer)
            return
        self.clients += 1
        self._writers.add(writer)
        peer = writer.get_extra_info("peername")
        framer = TcpFramer("request", max_len=self.max_request_len)
        try:
            while not self.dead:
                waiting = bool(framer.pending.strip(b" \r\n\t"))
                try:
                    data = await asyncio.wait_for(reader.read(4096),
                                                  self.partial_timeout if waiting else self.idle_timeout)
                except asyncio.TimeoutError:
                    if waiting:  # a request that never ended: closed out, NAK (§8)
                        if not await self._handle(writer, peer, framer.flush()):
                            return
                        continue
                    self._log(f"{peer}: silent for {self.idle_timeout:g} s, dropped")
                    return
                if not data:
                    return
                if self.observer:
                    self.observer(self.clock(), "rx", data, peer)
                if "overflow-4096" in self.faults and len(framer.pending) + len(data) > VENDOR_READ:
                    self._buffer_overflow(peer, len(framer.pending) + len(data))
                    return
                if "one-read-one-request" in self.faults:
                    messages = [data]
                else:
                    messages = []
                    for m in framer.feed(data):
                        if isinstance(m, TcpOverflow):
                            self._log(f"{peer}: request longer than {self.max_request_len} bytes, dropped")
                            return
                        # a request that ends past the limit is refused unread (NAK), as one
                        # that never ends is dropped above
                        messages.append(m.raw if m.end - m.offset <= self.max_request_len else None)
                for msg in messages:
                    if msg is None:
                        self._log(f"{peer}: request longer than {self.max_request_len} bytes, refused")
                        if "no-nak" not in self.faults:
                            await self._write(writer, NAK, peer)
                        continue
                    if not await self._handle(writer, peer, msg):
                        return
        except (ConnectionError, asyncio.IncompleteReadError):
            return
        finally:
            self.clients -= 1
            self._writers.discard(writer)
            if "leak-connections" in self.faults:
                self._leaked.append(writer)  # never closed: the descriptor stays taken
            else:
                writer.close()

    async def _handle(self, writer, peer, msg) -> bool:
        """Answer one request; False when the connection (or the server) is gone."""
        msg = msg.strip(b" \r\n\t")
        if "long-field-crash" in self.faults and any(len(f) > 32 for f in msg.split(b",")):
            return False
        if "token-table-16" in self.faults:
            tokens = msg.split(b",")
            if len(tokens) > VENDOR_TOKENS:  # written past the table: the handler dies
                self._log(f"{peer}: {len(tokens)} tokens overrun the 16-token table")
                return False
            msg = b",".join(t[:VENDOR_TOKEN_LEN] for t in tokens)  # each slot keeps 15 characters
        if "null-param-crash" in self.faults and self._too_few_params(msg):
            self._null_param_read(peer, msg)
            return False
        answer = self.robot.handle(msg, self.clock())
        for r in self.robot.rejections:
            self._log(f"{peer}: rejected {r}")
        self.robot.rejections.clear()
        if answer is not None:
            await self._write(writer, answer, peer)
        return True

    def _too_few_params(self, msg) -> bool:
        parts = msg.decode("latin-1").split(",")
        if len(parts) < 4 or parts[0] != "DS":
            return False
        cmd = self.robot.grammar.commands.get(parts[3])
        if cmd is None:
            return False
        required = sum(1 for f in cmd.params if not f.optional and not f.repeat)
        return len(parts) - 5 < required

    # Each crash fault crashes at a line of its own, so a crash report (faulthandler's, read by
    # transport.crash_report) names where, and two faults are two crash sites.
    def _null_param_read(self, peer, msg):
        """null-param-crash: the vendor's handler reads a parameter that is not there."""
        self._log(f"crash (fault): {peer}: {msg[:60]!r} has too few parameters: NULL read")
        if self.real_crashes:
            ctypes.string_at(0)   # the NULL read itself: SIGSEGV
        self._crash()

    def _buffer_overflow(self, peer, n):
        """overflow-4096: the vendor's read buffer is written past its end."""
        self._log(f"crash (fault): {peer}: {n} bytes overflow the {VENDOR_READ}-byte buffer")
        if self.real_crashes:
            ctypes.string_at(0)   # the write past the buffer hits what it should not: SIGSEGV
        self._crash()

    def _crash(self):
        """In a thread: as if the process died, every connection and the listening socket go."""
        self.dead = True
        self.close()
        self.drop_clients()

    async def _write(self, writer, answer, peer):
        if self.observer:
            self.observer(self.clock(), "tx", answer, peer)
        if "split-answer" in self.faults and len(answer) >= 3:
            third = len(answer) // 3
            for i, piece in enumerate((answer[:third], answer[third:2 * third], answer[2 * third:])):
                if i:
                    await asyncio.sleep(0.08)
                writer.write(piece)
                await writer.drain()
            return
        writer.write(answer)
        await writer.drain()

    def _log(self, msg):
        print(msg, file=sys.stderr, flush=True)

    def close(self):
        if self.server:
            self.server.close()

    def drop_clients(self):
        """Close every client connection: their handlers see the end and return."""
        for w in list(self._writers) + self._leaked:
            w.close()
        self._leaked.clear()
        for t in list(self._sleepers):
            t.cancel()


def run_tcp_server(host, port, profile=None, revision=None, state_dir=None, faults=(),
                   make_checker=None, report_path=None) -> int:
    """make_checker(grammar): a client checker (clientcheck's, given by the CLI: a server
    does not reach up into the suite), or None."""
    profile = profile or default_profile()
    tcp = profile.board("tcp")
    robot = TcpRobot(revision or profile.revision_for("tcp"), state_dir, faults, time.monotonic(),
                     tcp.get("max_name_len", 64))
    checker = make_checker(robot.grammar) if make_checker else None
    server = TcpServer(robot, tcp.get("max_request_len", 4096), tcp.get("idle_timeout_s", 300),
                       observer=checker.observe if checker else None,
                       partial_timeout=tcp.get("partial_request_ms", 500) / 1000,
                       real_crashes=True)  # as a segfault ends the vendor's server
    if ending_the_process(server.faults):
        faulthandler.enable()   # the crash's report on stderr: the error and the line
        _no_core_files()

    async def main():
        try:
            h, p = await server.start(host, port)
        except OSError as exc:
            print(f"error: cannot listen on {host}:{port}: {exc.strerror}", file=sys.stderr)
            return 2
        print(f"listening on {h}:{p}", flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        if sys.stdin and not sys.stdin.closed and not sys.stdin.isatty():
            try:
                loop.add_reader(sys.stdin, _stdin_event, robot)  # event lines, as on the boards
            except (ValueError, OSError, PermissionError):
                pass
        await stop.wait()
        server.close()
        return 0

    rc = asyncio.run(main())
    if checker:
        checker.finish(report_path)
        if checker.failed():
            return 1
    return rc


def _no_core_files():
    try:
        import resource
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    except (ImportError, ValueError, OSError):
        pass


def _stdin_event(robot):
    line = sys.stdin.readline()
    if not line:
        asyncio.get_running_loop().remove_reader(sys.stdin)
        return
    words = line.split()
    if words:
        try:
            print(f"event: {robot.event(words[0], *words[1:])}", file=sys.stderr, flush=True)
        except (ValueError, IndexError) as exc:
            print(f"event error: {exc}", file=sys.stderr, flush=True)


def start_tcp_thread(host="127.0.0.1", port=0, **robot_kw):
    """A reference TCP module in a background thread (tests, `check tcp --target reference`).
    Returns (server, (host, port), stop) where stop() ends it."""
    import threading
    robot_kw.setdefault("now", time.monotonic())
    quiet = robot_kw.pop("quiet", False)
    idle_timeout = robot_kw.pop("idle_timeout", 300.0)
    robot = TcpRobot(**robot_kw)
    server = TcpServer(robot, idle_timeout=idle_timeout)
    if quiet:
        server._log = lambda msg: None
    ready = threading.Event()
    box = {}

    def run():
        loop = asyncio.new_event_loop()
        box["loop"] = loop
        box["addr"] = loop.run_until_complete(server.start(host, port))
        ready.set()
        loop.run_forever()
        # End the client tasks inside the loop, so their `finally` (writer.close) runs while
        # it can: a loop closed under them prints "Task was destroyed" tracebacks at exit.
        server.close()
        server.drop_clients()  # (cancelling the tasks instead trips asyncio 3.11's own callback)
        tasks = [t for t in asyncio.all_tasks(loop) if not t.done()]
        if tasks:
            loop.run_until_complete(asyncio.wait(tasks, timeout=2))
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()

    t = threading.Thread(target=run, daemon=True, name="tcp-module")
    t.start()
    ready.wait(5)
    server.thread = t   # (a harness in this process counts its waits for a CPU as the host's)

    def stop():
        try:
            box["loop"].call_soon_threadsafe(box["loop"].stop)
        except RuntimeError:  # already stopped
            pass
        t.join(5)

    return server, box["addr"], stop
