"""examples/vendor_host.py, a host written to the vendor host's conventions (PROTOCOL.md §8),
gets what it expects from the reference boards under the default profile on every call, and
clientcheck reports exactly its one deliberate mistake: CX right after DB11."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

HOST = str(Path(__file__).resolve().parent.parent / "examples" / "vendor_host.py")


def clientcheck(board, tmp_path, *options):
    report = tmp_path / f"{board}.json"
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "clientcheck", board,
                        "--report", str(report), *options, "--", sys.executable, HOST, board, "{port}"],
                       capture_output=True, text=True, timeout=120)
    return r, json.loads(report.read_text())


@pytest.mark.parametrize("board, mistakes", [
    ("drive", [("servo-off-command-while-servo-on", "02 43 58 30 3b 30 3b 30 03 28")]),  # CX0;0;0
    ("power", []),
])
def test_the_vendor_host_gets_success_and_only_its_mistake_is_reported(board, mistakes, tmp_path):
    r, report = clientcheck(board, tmp_path)
    lines = r.stdout.splitlines()
    assert not [l for l in lines if l.startswith("FAIL ")], r.stdout  # the host's own lines
    last = lines[-1]  # the host itself exited 0, said apart from what its frames broke
    assert ("the client process itself exited 0," if mistakes else "the client exited 0") in last, last
    refused = [l for l in lines if l.startswith("expected-refusal")]
    assert len(refused) == (1 if board == "drive" else 0) and all("CX0;0;0" in l for l in refused)
    assert [(v["rule"], v["frame"]) for v in report["violations"]] == mistakes
    assert report["not_checked"] == []  # on a pty even the unread-answer rule was checked
    assert r.returncode == (1 if mistakes else 0)


def test_against_the_manual_reading_the_vendor_host_fails(tmp_path):
    r, _ = clientcheck("drive", tmp_path, "--profile", "manual")
    failed = [l for l in r.stdout.splitlines() if l.startswith("FAIL ")]
    assert any("motor error bytes 0x32 0x32" in l for l in failed)  # it would send CG + DB11
    assert any("heading 9000" in l for l in failed) and any("PE255" in l for l in failed)
