"""asyncio server for the reference TCP/IP module: many clients, one robot (tcp_robot.py).

A request ends at its ',XX': one read may hold part of a request or several, and both work.
Safety: a request longer than `max_request_len`, or a client silent for `idle_timeout` seconds,
is dropped without harming the others. Faults that are about the transport (split answers, one
read taken as one request, a crash on a long field) live here; the rest live in the robot.
"""
from __future__ import annotations

import asyncio
import signal
import sys
import time

from tetra_conformance.spec.tcp_stream import TcpFramer, TcpOverflow

from .tcp_robot import TcpRobot


class TcpServer:
    def __init__(self, robot: TcpRobot, max_request_len=4096, idle_timeout=300.0,
                 clock=time.monotonic, observer=None):
        self.robot = robot
        self.max_request_len = max_request_len
        self.idle_timeout = idle_timeout
        self.clock = clock
        self.observer = observer
        self.faults = robot.faults
        self.clients = 0
        self._writers: set = set()
        self.server = None

    async def start(self, host="127.0.0.1", port=5100):
        self.server = await asyncio.start_server(self._client, host, port)
        sock = self.server.sockets[0].getsockname()
        return sock[0], sock[1]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        self.clients += 1
        self._writers.add(writer)
        peer = writer.get_extra_info("peername")
        framer = TcpFramer("request", max_len=self.max_request_len)
        try:
            while True:
                try:
                    data = await asyncio.wait_for(reader.read(4096), self.idle_timeout)
                except asyncio.TimeoutError:
                    self._log(f"{peer}: silent for {self.idle_timeout:g} s, dropped")
                    return
                if not data:
                    return
                if self.observer:
                    self.observer(self.clock(), "rx", data, peer)
                if "one-read-one-request" in self.faults:
                    messages = [data]
                else:
                    messages = []
                    for m in framer.feed(data):
                        if isinstance(m, TcpOverflow):
                            self._log(f"{peer}: request longer than {self.max_request_len} bytes, dropped")
                            return
                        messages.append(m.raw)
                for msg in messages:
                    msg = msg.strip(b" \r\n\t")
                    if "long-field-crash" in self.faults and any(len(f) > 32 for f in msg.split(b",")):
                        return
                    answer = self.robot.handle(msg, self.clock())
                    for r in self.robot.rejections:
                        self._log(f"{peer}: rejected {r}")
                    self.robot.rejections.clear()
                    if answer is not None:
                        await self._write(writer, answer, peer)
        except (ConnectionError, asyncio.IncompleteReadError):
            return
        finally:
            self.clients -= 1
            self._writers.discard(writer)
            writer.close()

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
        for w in list(self._writers):
            w.close()


def run_tcp_server(host, port, profile=None, revision=None, state_dir=None, faults=(),
                   strict=False, report_path=None) -> int:
    from tetra_conformance.spec import default_profile
    profile = profile or default_profile()
    tcp = profile.board("tcp")
    robot = TcpRobot(revision or profile.revision_for("tcp"), state_dir, faults, time.monotonic(),
                     tcp.get("max_name_len", 64))
    checker = None
    if strict:
        from tetra_conformance.conformance.clientcheck import TcpClientChecker
        checker = TcpClientChecker(robot.grammar)
    server = TcpServer(robot, tcp.get("max_request_len", 4096), tcp.get("idle_timeout_s", 300),
                       observer=checker.observe if checker else None)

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

    def stop():
        try:
            box["loop"].call_soon_threadsafe(box["loop"].stop)
        except RuntimeError:  # already stopped
            pass
        t.join(5)

    return server, box["addr"], stop
