"""Correct host: a port with a short read timeout (50 ms); `read(64)` returns what came within
it, read again until the answer is whole."""
import sys

import serial

from host_session import Answer, args, finish, session

board, port = args()
s = serial.Serial(port, 115200, timeout=0.05)
answers = []
for req in session(board):
    s.write(req.raw)
    a = Answer(board, req)
    while not a.done:
        a.feed(s.read(64))
    answers.append(a)
s.close()
sys.exit(finish(answers))
