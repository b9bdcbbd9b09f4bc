"""Buggy host: sends a request and, without waiting for its answer, the next one (two
writes); then reads both answers."""
import serial

from host_session import Answer, args, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
reqs = session(board)
for first, second in zip(reqs[0::2], reqs[1::2]):
    s.write(first.raw)
    s.write(second.raw)
    for req in (first, second):
        a = Answer(board, req)
        while not a.done:
            a.feed(s.read(1))
s.close()
