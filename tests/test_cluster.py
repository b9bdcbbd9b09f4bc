"""Scale-out on Dask: shards of a fuzz campaign send exactly the single campaign's inputs and
find what it finds; replay reports merge into the serial one whatever order tasks end in; and
a real LocalCluster of two worker processes (bound to 127.0.0.1) for replay and for fuzz."""
import json
import random
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from capture_traffic import write_traffic
from tetra_conformance.captures.cluster_replay import merge as merge_replays, replay_task
from tetra_conformance.captures.slices import plan_slices
from tetra_conformance.captures.writer import CaptureWriter
from tetra_conformance.fuzz.campaign import Campaign
from tetra_conformance.fuzz.cluster import FromCase, Shard, input_at, merge, plan, run_shard, settle_task
from tetra_conformance.fuzz.generate import SerialGenerator
from tetra_conformance.fuzz.openers import opener_for
from tetra_conformance.fuzz.oracle import SerialOracle
from tetra_conformance.spec import default_profile, serial_grammar

pytest.importorskip("distributed")

PROFILE = default_profile()
G = serial_grammar(PROFILE.revision, PROFILE)
SAMPLES = Path(__file__).resolve().parent.parent / "captures" / "samples"


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                          capture_output=True, text=True, timeout=120, **kw)


def _parts(faults):
    def make(target):
        gen = SerialGenerator(G, "drive", PROFILE, real_link=False)
        return (opener_for("drive", target, PROFILE, PROFILE.revision, faults, False),
                SerialOracle(G, "drive", PROFILE), gen, ())
    return make


@settings(max_examples=20)
@given(st.integers(0, 2**32), st.integers(1, 300), st.lists(st.integers(0, 300), max_size=4))
def test_shards_send_exactly_the_inputs_of_one_campaign(seed, cases, cuts):
    """Split [0, cases) anywhere: each shard's generator, started at its first case, draws the
    inputs the single campaign draws there, and input_at(seed, case) is that case's input."""
    gen = SerialGenerator(G, "drive", PROFILE, real_link=False)
    rnd = random.Random(seed)
    single = [gen.case(rnd) for _ in range(cases)]
    bounds = sorted({0, cases, *(c for c in cuts if c < cases)})
    sharded = []
    for a, b in zip(bounds, bounds[1:]):
        shard_gen, shard_rnd = FromCase(gen, a), random.Random(seed)
        sharded += [shard_gen.case(shard_rnd) for _ in range(b - a)]
    assert sharded == single
    case = cases // 2
    assert input_at(gen, seed, case) == single[case]


@given(st.integers(1, 10_000), st.integers(1, 8), st.integers(1, 8))
def test_a_plan_covers_every_case_once(cases, workers, devices):
    targets = [f"/dev/ttyUSB{i}" for i in range(devices)] if devices > 1 else ["reference"]
    shards = plan(cases, targets, workers)
    assert [s.first_case for s in shards] == [sum(x.cases for x in shards[:i]) for i in range(len(shards))]
    assert sum(s.cases for s in shards) == cases and all(s.cases > 0 for s in shards)
    if devices > 1:  # one shard per board in the rack, never two on one board
        assert len({s.target for s in shards}) == len(shards) <= devices
    assert len(plan(cases, ["/dev/ttyUSB0"], workers)) == 1  # one device: one shard


@settings(max_examples=6, deadline=None)
@given(st.lists(st.integers(1, 799), min_size=1, max_size=3, unique=True))
def test_sharded_findings_are_the_single_campaigns_over_random_splits(cuts):
    """In-process shards (run_shard, as a worker runs it) of a campaign on a faulty model: the
    merged findings are the single campaign's, one per cause, at the same first case."""
    faults, cases = ("no-range-checks", "malformed-0x30"), 800
    make = _parts(faults)
    opener, oracle, gen, ends = make("model")
    single = Campaign(board="drive", opener=opener, oracle=oracle, generator=gen, seed=5,
                      cases=cases, max_findings=50).run()
    bounds = [0, *sorted(cuts), cases]
    shards = [Shard(i, "model", a, b - a) for i, (a, b) in enumerate(zip(bounds, bounds[1:]))]
    results = [run_shard(s, make, 5, 50, {"board": "drive"}) for s in reversed(shards)]
    merged, _ = merge(results)
    assert merged.cases == cases
    assert [(f.signature, f.case) for f in merged.findings] == [(f.signature, f.case) for f in single.findings]
    assert len(single.findings) >= 2  # both faults were found at all
    # shards leave shrinking to one task per cause after the merge: it ends where one campaign's does
    assert all(f.deferred for f in merged.findings)
    settled = [settle_task(make, "model", f, {"board": "drive"}) for f in merged.findings]
    assert all(confirmed for _, confirmed in settled)
    assert [f.input for f, _ in settled] == [f.input for f in single.findings]


def _capture(path, pieces):
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: 10**18) as w:
        for t, direction, data in pieces:
            w.add("drive", direction, data, 10**18 + int(t * 1e9))
    return path


@settings(max_examples=10, deadline=None)
@given(order=st.permutations(range(5)))
def test_replay_reports_merge_into_the_serial_report_whatever_order_tasks_end(order, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("merge")
    cg, ok = G.encode_request("CG"), b"\x02\x30\x03\x33"
    paths = [str(SAMPLES / "drive-faulty-late-lrc.mcap"), str(SAMPLES / "drive-every-command.mcap"),
             str(_capture(tmp / "late.mcap", [(0, "host_to_board", cg), (0.5, "board_to_host", ok)])),
             str(tmp / "missing.mcap"), str(SAMPLES / "power-every-command.mcap")]
    serial = [replay_task(p, PROFILE, None) for p in paths]
    done = {i: replay_task(paths[i], PROFILE, None) for i in order}
    merged = merge_replays(paths, done)
    as_json = lambda rs: [r.to_json() if hasattr(r, "to_json") else list(r) for r in rs]  # noqa: E731
    assert as_json(merged) == as_json(serial)
    assert any(getattr(r, "violations", None) for r in merged)  # a report that can differ


def test_replay_and_fuzz_on_a_local_cluster_of_two_workers(tmp_path):
    """One real LocalCluster per command (two worker processes): the merged replay report is the
    serial one byte for byte; the sharded campaign finds what one campaign of the same cases
    finds, and every finding replays alone from its file."""
    args = ["replay", SAMPLES, "--json"]
    serial, cluster = cli(*args, tmp_path / "s.json"), cli(*args, tmp_path / "c.json", "--workers", 2)
    assert serial.returncode == cluster.returncode == 1, cluster.stderr
    assert (tmp_path / "s.json").read_bytes() == (tmp_path / "c.json").read_bytes()
    assert serial.stdout == cluster.stdout and "Traceback" not in cluster.stderr

    # large captures as time slices: one stitched, one damaged inside (so replayed whole again)
    big = write_traffic(tmp_path / "big.mcap", 5)
    damaged = tmp_path / "damaged.mcap"
    data = bytearray(big.read_bytes())
    at = plan_slices(str(big), cuts=[0, 1]).offsets[6] + 40
    data[at:at + 16] = bytes(16)
    damaged.write_bytes(bytes(data))
    args = ["replay", big, damaged, "--json"]
    serial = cli(*args, tmp_path / "s2.json")
    cluster = cli(*args, tmp_path / "c2.json", "--workers", 2, "--slice-mb", 0.01)
    assert serial.returncode == cluster.returncode == 2, cluster.stderr
    assert (tmp_path / "s2.json").read_bytes() == (tmp_path / "c2.json").read_bytes()
    assert serial.stdout == cluster.stdout
    assert "1 large capture(s) replayed as" in cluster.stderr, cluster.stderr
    assert "damaged.mcap: replayed whole, its slices could not be stitched" in cluster.stderr

    # two seeded faults, neither answering every case wrong (which would hide the other)
    fuzz = ["fuzz", "drive", "--target", "model", "--fault", "no-range-checks", "--fault",
            "malformed-0x30", "--cases", 1500, "--seed", 3, "--max-findings", 50]
    one = cli(*fuzz, "--json", tmp_path / "one.json", "--findings", tmp_path / "one")
    two = cli(*fuzz, "--json", tmp_path / "two.json", "--findings", tmp_path / "two", "--workers", 2)
    assert one.returncode == two.returncode == 1, two.stderr
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("one.json", "two.json"))
    assert b["cases"] == a["cases"] == 1500 and len(b["shards"]) == 2
    assert [(f["rule"], f["case"]) for f in b["findings"]] == [(f["rule"], f["case"]) for f in a["findings"]]
    assert len(a["findings"]) >= 2  # both faults found: a merge that lost one would show
    for f in b["findings"]:
        r = cli("fuzz", "drive", "--target", "model", "--replay", f["file"])
        assert r.returncode == 1 and "reproduced" in r.stdout, (f, r.stdout, r.stderr)
