"""Coverage-guided fuzzing of our own parsers with atheris: the serial stream decoder (and the
grammar behind it), the TCP parser, and the capture reader. Each may only ever raise the
project's own error types; anything else is a bug, and atheris stops with the input.

    python fuzz/atheris_harness.py stream|tcp|capture [atheris/libFuzzer options, e.g. -runs=100000]

Without atheris installed it runs the same targets on seeded random inputs (no coverage).
"""
from __future__ import annotations

import io
import os
import random
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from tetra_conformance.captures.reader import CaptureError  # noqa: E402
from tetra_conformance.captures.replay import replay_file  # noqa: E402
from tetra_conformance.spec import GrammarError, ProfileError, StreamDecoder, default_profile, serial_grammar  # noqa: E402
from tetra_conformance.spec.fields import PayloadError  # noqa: E402
from tetra_conformance.spec.tcp_module import NAK, TcpError, tcp_grammar  # noqa: E402

PROJECT_ERRORS = (GrammarError, TcpError, CaptureError, PayloadError, ProfileError)
PROFILE = default_profile()
GRAMMAR = serial_grammar("manual", PROFILE)
TCP = tcp_grammar("2024-01-25")


def stream_target(data: bytes):
    """Feed the bytes in pieces the input chooses, in a direction it chooses; decode frames."""
    if not data:
        return
    direction = ("request", "reply", "any")[data[0] % 3]
    dec = StreamDecoder(direction, max_frame_len=64, inter_byte_timeout=0.05)
    if data[0] & 0x80:
        dec.expect(data[0] & 0x1F or None)
    pos, t = 1, 0.0
    while pos < len(data):
        n = 1 + data[pos] % 16
        t += (data[pos] >> 4) * 0.01  # a pause before the piece, sometimes past the timeout
        chunk = data[pos + 1:pos + 1 + n]
        pos += 1 + n
        for ev in dec.feed(chunk, t):
            if hasattr(ev, "raw") and not hasattr(ev, "reason"):
                try:
                    GRAMMAR.decode(ev.raw, None)
                    GRAMMAR.decode(ev.raw, "drive", "BV")
                except PROJECT_ERRORS:
                    pass
    dec.flush(t)


def tcp_target(data: bytes):
    for msg in TCP.split(data) + [data]:
        try:
            d = TCP.decode(msg)
            d.to_json()
        except PROJECT_ERRORS:
            pass


def capture_target(data: bytes):
    try:
        replay_file(io.BytesIO(data), PROFILE)
    except PROJECT_ERRORS:
        pass


TARGETS = {"stream": stream_target, "tcp": tcp_target, "capture": capture_target}


def _seeds(name):
    """A few well-formed inputs to start from."""
    if name == "capture":
        here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "captures", "samples")
        return [open(os.path.join(here, f), "rb").read() for f in sorted(os.listdir(here)) if f.endswith(".mcap")]
    if name == "tcp":
        t = tcp_grammar()
        return [t.encode_request("STATUS"), t.encode_response("STATUS", (100, 0, 0, 2, 0)), NAK]
    g = serial_grammar()
    cg = g.lookup("CG", "drive")
    request, answer = g.encode_request("CG", (), "drive"), g.encode_reply(cg)
    return [b"\x00" + bytes([len(request)]) + request, b"\x01" + bytes([len(answer)]) + answer]


def _instrument_what_the_targets_run(atheris):
    """Coverage for what the targets run: this project (with the decoders generated from the
    grammar) and the libraries that parse for it (construct, mcap and its decompressors). Not
    the standard library: atheris.instrument_all() took its 5,000 functions too, some 80 s of
    CPU before the first input, which a loaded machine turned into many minutes."""
    import gc
    import types
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    libs = tuple(f"{os.sep}{name}{os.sep}" for name in ("construct", "mcap", "lz4", "zstandard"))
    for obj in gc.get_objects():
        if not isinstance(obj, types.FunctionType):
            continue
        where = obj.__code__.co_filename
        installed = "-packages" in where   # (a virtual environment may sit inside the checkout)
        if (where.startswith(here) and not installed) or where.startswith("<generated decoder") or (
                installed and any(lib in where for lib in libs)):
            try:
                atheris.instrument_func(obj)
            except Exception:  # noqa: BLE001 (atheris refuses a few code objects: left as they are)
                pass


def main(argv):
    if len(argv) < 2 or argv[1] not in TARGETS:
        print(__doc__, file=sys.stderr)
        return 2
    name, target = argv[1], TARGETS[argv[1]]
    try:
        import atheris
    except ImportError:
        print("atheris is not installed: running seeded random inputs instead (no coverage)",
              file=sys.stderr)
        rnd = random.Random(0)
        seeds = _seeds(name)
        for i in range(20000):
            base = bytearray(rnd.choice(seeds))
            for _ in range(rnd.randint(0, 8)):
                if base:
                    base[rnd.randrange(len(base))] = rnd.randrange(256)
            target(bytes(base[:rnd.randint(0, len(base))]))
        print("20000 inputs, no foreign exception", file=sys.stderr)
        return 0
    _instrument_what_the_targets_run(atheris)
    args = argv[2:]
    if not any(not a.startswith("-") for a in args):  # no corpus directory given: start from seeds
        import tempfile
        corpus = tempfile.mkdtemp(prefix=f"tetra-atheris-{name}-")
        for i, seed in enumerate(_seeds(name)):
            with open(os.path.join(corpus, f"seed-{i}"), "wb") as fh:
                fh.write(seed)
        args.append(corpus)
    atheris.Setup([argv[0]] + args, target)
    atheris.Fuzz()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
