"""Buggy host: sends every request and never reads an answer (20 ms between requests, so each
answer has come before the next request)."""
import time

import serial

from host_session import args, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
for req in session(board):
    s.write(req.raw)
    time.sleep(0.02)
s.close()
