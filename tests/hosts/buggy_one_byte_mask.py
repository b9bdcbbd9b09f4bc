"""Buggy host for the power board: sends PO / PE masks as the vendor's power driver does, one
byte value + '0' (the vendor-host profile's grammar encodes them so), to a board whose profile
reads decimal digits. Masks of 10 and more, where the two encodings differ; every answer is
read whole."""
import serial

from host_session import args, grammar, read_whole

board, port = args()
vendor = grammar("vendor-host")
s = serial.Serial(port, 115200, timeout=1)
for code in ("PO", "PE"):
    cmd = vendor.lookup(code, board)
    lo, hi = vendor.field_range(cmd, cmd.request.fields[0], {})
    for mask in sorted({10, int(hi)}):
        read_whole(s, board, vendor.encode_request(code, [mask], board))
s.close()
