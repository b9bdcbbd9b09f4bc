"""Buggy host for the drive board: turns the servo on, then sends CX (set coordinates), which
needs the servo off (the vendor host's odometry reset right after DB11); every answer is read
whole."""
import serial

from tetra_conformance.spec.procedures import SETUP, sample_values

from host_session import args, grammar, read_whole

board, port = args()
g = grammar()
cx = g.lookup("CX", board)
s = serial.Serial(port, 115200, timeout=1)
code, values = SETUP["servo_on"]
read_whole(s, board, g.encode_request(code, list(values), board))
read_whole(s, board, g.encode_request(cx.code, sample_values(g, g.profile, cx, "mid"), board))
code, values = SETUP["servo_off"]
read_whole(s, board, g.encode_request(code, list(values), board))
s.close()
