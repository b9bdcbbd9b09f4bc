"""A long write to a target that no longer reads, cut short when the command leaves (Ctrl-C,
SIGTERM: transport.streams._stop_writing), on a real pty and a real loopback socket: the writer
ends at once, and the stream is usable again afterwards (a restore after Ctrl-C goes through
whole)."""
from __future__ import annotations

import os
import socket
import threading
import time

from tetra_conformance.transport.streams import SerialStream, TcpStream, _stop_writing

AA = b"\x02AA\x03\x03"
SERIAL_BIG = AA * 20_000      # 100 kB: more than a pty holds
TCP_BIG = AA * 8_000_000      # 40 MB: more than a loopback connection's buffers grow to


def _blocked_writer(stream, data):
    writer = threading.Thread(target=stream.write_concurrently, args=(data,), daemon=True)
    writer.start()
    writer.join(0.3)
    assert writer.is_alive(), "the write did not block: the peer read it all"
    return writer


def _a_new_connection_carries_the_next_write(server, stream):
    second, _ = server.accept()
    with second:
        stream.write(AA)
        second.settimeout(5)
        assert second.recv(16) == AA


def test_a_tcp_write_to_a_module_that_stopped_reading_ends_and_the_stream_connects_again():
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)   # (the accepted one's too)
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    server.settimeout(5)
    stream = TcpStream("127.0.0.1", port)
    first, _ = server.accept()                      # never read: the send blocks
    try:
        writer = _blocked_writer(stream, TCP_BIG)
        t0 = time.monotonic()
        _stop_writing(stream, writer)
        assert not writer.is_alive() and time.monotonic() - t0 < 5
        _a_new_connection_carries_the_next_write(server, stream)   # the restore's
    finally:
        stream.close()
        first.close()
        server.close()


def test_a_tcp_writer_scheduled_after_the_cancel_still_gets_a_new_connection():
    # the writer thread may start only after _stop_writing cancelled (a loaded host): its
    # failing send must not undo the cancel, or what follows would go nowhere
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5)
    stream = TcpStream("127.0.0.1", server.getsockname()[1])
    first, _ = server.accept()
    try:
        stream.cancel_write()
        stream.write_concurrently(AA * 1000)      # starts late: the connection is already shut
        stream.forget_cancel()
        _a_new_connection_carries_the_next_write(server, stream)
    finally:
        stream.close()
        first.close()
        server.close()


def test_a_serial_write_to_a_board_that_stopped_reading_ends_and_the_next_write_is_whole():
    master, slave = os.openpty()
    stream = SerialStream(os.ttyname(slave))
    try:
        writer = _blocked_writer(stream, SERIAL_BIG)
        _stop_writing(stream, writer)
        assert not writer.is_alive()
        while os.read(master, 1 << 16) and _pending(master):   # the board reads again
            pass
        stream.write(AA)                   # not cut short by a kept cancel
        got = b""
        deadline = time.monotonic() + 5
        while not got.endswith(AA) and time.monotonic() < deadline:
            got += os.read(master, 1 << 16)
        assert got.endswith(AA)
    finally:
        stream.close()
        os.close(master)
        os.close(slave)


def _pending(fd):
    import select
    return bool(select.select([fd], [], [], 0.05)[0])
