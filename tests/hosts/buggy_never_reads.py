"""Buggy host: sends every request and never reads an answer. Before each next request it
waits until the answer has come (its input queue, `in_waiting`, grew: looking at the count
reads nothing), so each answer is shown waiting when the next request arrives, however slow
the board is on a loaded machine (a fixed 20 ms pause was not: a board lagging behind it
answered after the next request had come, which shows nothing)."""
import time

import serial

from host_session import ANSWER_WITHIN, args, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
for req in session(board):
    before = s.in_waiting
    s.write(req.raw)
    deadline = time.monotonic() + ANSWER_WITHIN
    while req.expect.answers and s.in_waiting <= before and time.monotonic() < deadline:
        time.sleep(0.005)
s.close()
