"""The attacks of issue 15, each as the issue writes it: every one ends with exit 1 or 2 and one
clear line, in seconds, in bounded memory (tests/hostile.py measures both)."""
import pytest

from hostile import assert_handled, error_lines, run_cli
from hostile_files import bomb_capture


# --- 1. a decompression bomb in a capture chunk ---------------------------------------------------

@pytest.mark.parametrize("claimed", [0, 1000])
def test_replay_of_a_decompression_bomb_stops_at_the_claimed_size(tmp_path, claimed):
    bomb = tmp_path / "bomb.mcap"
    offset = bomb_capture(bomb, claimed=claimed, inflated=1 << 30)  # 32 KB that inflates to 1 GiB
    assert bomb.stat().st_size < 40_000
    r = run_cli(["replay", bomb])
    assert_handled(r, megabytes=100)
    assert r.rc == 2
    assert f"chunk at byte {offset} claims {claimed} bytes" in r.out.replace("\n", " ")
    assert r.seconds < 5


def test_reader_names_the_bomb_chunk(tmp_path):
    from tetra_conformance.captures.reader import Stopped, read_capture
    bomb = tmp_path / "bomb.mcap"
    offset = bomb_capture(bomb, claimed=100, inflated=8 << 20)
    items = list(read_capture(bomb))
    assert isinstance(items[-1], Stopped)
    assert f"chunk at byte {offset} claims 100 bytes" in items[-1].reason
    assert "decompression bomb" in items[-1].reason
