"""The one I/O edge to a device under test (like pyserial's SerialBase with URL handlers):
open a target by device path, pyserial URL, HOST:PORT or `reference`, read with the inter-byte
rules, and drain, every drain bounded by bytes and time. `check` (conformance/links.py), `fuzz`
(fuzz/targets.py, fuzz/openers.py) and `record` (captures/recorder.py) go through here.

    address = parse_target("/dev/ttyUSB0", board="drive")   # -> Address(kind="serial", ...)
    stream = open_stream(address)                          # SerialStream | TcpStream
    stream.write(b"..."); stream.read(0.05); stream.drain()  # drain raises Babbling
"""
from .address import Address, AddressError, parse_target
from .streams import (DRAIN_MAX_BYTES, DRAIN_MAX_S, WRITE_ALONE, Babbling, SerialStream, Stream, TcpStream,
                      TransportError, UnaskedWatch, open_serial, open_stream, reattach, write_all,
                      write_reading)

__all__ = ["Address", "AddressError", "parse_target", "DRAIN_MAX_BYTES", "DRAIN_MAX_S", "WRITE_ALONE",
           "Babbling",
           "SerialStream", "Stream", "TcpStream", "TransportError", "UnaskedWatch", "open_serial",
           "open_stream", "reattach", "write_all", "write_reading"]
