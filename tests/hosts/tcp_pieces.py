"""Correct TCP client of the module: send a request, read the answer as it comes, in small
pieces (`recv(5)`), until the framer has a whole message."""
import socket
import sys

from host_session import TcpAnswer, tcp_session

host, port = sys.argv[-1].rsplit(":", 1)
c = socket.create_connection((host, int(port)), timeout=5)
answers = []
for code, raw in tcp_session():
    c.sendall(raw)
    a = TcpAnswer(code)
    while not a.done:
        a.feed(c.recv(5))
    answers.append(a)
c.close()
problems = [p for p in (a.problem() for a in answers) if p]
for p in problems:
    print(f"host: {p}", file=sys.stderr)
sys.exit(1 if problems else 0)
