"""The inputs of the whole-process benchmarks (issue 25), made once and kept in a folder.

    python bench/inputs.py [--dir DIR] [--frames 1000000] [--captures 8] [--exchanges 400000]

- `drive-1m.bin`: --frames distinct drive request frames back to back, what `decode --stream
  --board drive` reads: 60 % BE and 10 % BH with random speeds (every one differs), the rest
  the drive board's polls (AA, AC0, AC1, CG).
- `be-NN.mcap`: --captures captures of --exchanges BE exchanges each (random speeds, every
  request differs from the ones before it; the board answers 0x30), written as the vendor
  tool's hex log and imported the way a user does it (`tetra-conform import hexlog`).

Every frame comes from the grammar's own encoder. A file that is already there with the same
parameters is kept (`inputs.json` in the folder says what made it).

`quick()` makes small ones (2,000 frames; 2 captures of 2,000 exchanges, written here rather
than through `import hexlog`) for the benches' quick mode (`--quick` or TETRA_BENCH_QUICK=1):
it shows a bench runs and prints its figure lines, in seconds; its figures mean nothing.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile

from tetra_conformance.spec import serial_grammar

DRIVE_POLLS = ("AA", "AC0", "AC1", "CG")
DEFAULT_DIR = os.path.join(tempfile.gettempdir(), "tetra-bench-inputs")


def drive_frames(n: int, seed: int = 1) -> bytes:
    """n drive requests: 60 % BE, 10 % BH (random speeds), 30 % polls."""
    g = serial_grammar()
    rnd = random.Random(seed)
    out = []
    for _ in range(n):
        r = rnd.random()
        if r < 0.7:
            code = "BE" if r < 0.6 else "BH"
            out.append(g.encode_request(code, [rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)], "drive"))
        else:
            out.append(g.encode_request(rnd.choice(DRIVE_POLLS), (), "drive"))
    return b"".join(out)


def be_hexlog(n: int, seed: int) -> str:
    """n BE exchanges as the vendor tool logs them (captures/hexlog.py): request, then 0x30."""
    g = serial_grammar()
    rnd = random.Random(seed)
    ok = g.encode_reply(g.lookup("BE", "drive"))
    answer = "—>> " + _tokens(ok)
    lines = []
    for _ in range(n):
        req = g.encode_request("BE", [rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)], "drive")
        lines.append("<<— " + _tokens(req))
        lines.append(answer)
    return "\n".join(lines) + "\n"


def _write_be(path, n, seed):
    """n BE exchanges written straight to a capture (the quick mode: no `import` process)."""
    from traffic import write_capture
    g = serial_grammar()
    rnd = random.Random(seed)
    ok = g.encode_reply(g.lookup("BE", "drive"))
    pairs = [(g.encode_request("BE", [rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)], "drive"), ok)
             for _ in range(n)]
    write_capture(path, pairs)


def _tokens(raw: bytes) -> str:
    return " ".join(f"[{b:02X}]" if b < 0x20 else f"{b:02X}" for b in raw)


QUICK = {"frames": 2000, "captures": 2, "exchanges": 2000}


def quick_mode(flag: bool = False) -> bool:
    """A bench's quick mode: its --quick flag, or TETRA_BENCH_QUICK=1 in the environment."""
    return flag or os.environ.get("TETRA_BENCH_QUICK", "") not in ("", "0")


def quick(log=print) -> dict:
    """The small inputs of the quick mode, in a folder of this process's own (benches run side
    by side do not race for it), removed when it exits."""
    import atexit
    import shutil
    folder = tempfile.mkdtemp(prefix="tetra-bench-quick-")
    atexit.register(shutil.rmtree, folder, True)
    return make(folder, log=log, via_import=False, **QUICK)


def make(folder=DEFAULT_DIR, frames=1_000_000, captures=8, exchanges=400_000, log=print,
         via_import=True) -> dict:
    """-> {"decode": path, "captures": [paths]}, made where missing."""
    os.makedirs(folder, exist_ok=True)
    want = {"frames": frames, "captures": captures, "exchanges": exchanges, "version": 1,
            **({} if via_import else {"via": "writer"})}
    stamp = os.path.join(folder, "inputs.json")
    try:
        with open(stamp) as f:
            have = json.load(f)
    except (OSError, ValueError):
        have = None
    out = {"decode": os.path.join(folder, f"drive-{frames}.bin"),
           "captures": [os.path.join(folder, f"be-{i:02}.mcap") for i in range(captures)]}
    if have == want and all(os.path.exists(p) for p in [out["decode"], *out["captures"]]):
        return out
    log(f"making the inputs in {folder} (once" + ("; about a minute per capture) ..." if via_import else ") ..."))
    with open(out["decode"], "wb") as f:
        f.write(drive_frames(frames))
    for i, path in enumerate(out["captures"]):
        if not via_import:
            _write_be(path, exchanges, seed=100 + i)
            continue
        log(f"  capture {i + 1}/{captures}: {exchanges:,} BE exchanges via `import hexlog`")
        hexlog = os.path.join(folder, "be.log")
        with open(hexlog, "w", encoding="utf-8") as f:
            f.write(be_hexlog(exchanges, seed=100 + i))
        subprocess.run([sys.executable, "-m", "tetra_conformance", "import", "hexlog", hexlog,
                        "-o", path, "--board", "drive", "--force"], check=True,
                       stdout=subprocess.DEVNULL)
        os.remove(hexlog)
    with open(stamp, "w") as f:
        json.dump(want, f)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=DEFAULT_DIR)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--captures", type=int, default=8)
    ap.add_argument("--exchanges", type=int, default=400_000)
    args = ap.parse_args()
    out = make(args.dir, args.frames, args.captures, args.exchanges)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
