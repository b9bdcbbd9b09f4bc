"""Serving the pages: a socket bound here (so "address in use" is a one-line error and port 0
gets a free port), uvicorn on it, and, for `--web`, an end when the run's process is gone."""
from __future__ import annotations

import os
import socket
import threading
import time


class WebError(Exception):
    pass


def bind(host: str, port: int) -> socket.socket:
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise WebError(f"--web {host}:{port}: {exc.strerror or exc}") from None
    sock = socket.socket(info[0], socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(info[4])
    except OSError as exc:
        sock.close()
        raise WebError(f"{host}:{port}: {exc.strerror or exc}") from None
    sock.listen(64)
    return sock


def serve(app, sock, parent_pid=None, ready=None):
    """Blocks until Ctrl-C, or until `parent_pid` is gone."""
    import uvicorn
    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                            timeout_graceful_shutdown=1)
    server = uvicorn.Server(config)
    if parent_pid:
        def watch():
            while not server.should_exit:
                if os.getppid() != parent_pid:   # the run's process ended, however it ended
                    server.should_exit = True
                time.sleep(0.3)
        threading.Thread(target=watch, daemon=True).start()
    if ready:
        ready(sock.getsockname())
    server.run(sockets=[sock])
