"""Time slices of one capture, replayed apart and stitched, give the whole-file report byte for
byte as JSON (and the same latencies), over random captures and random cuts; a wrong notion
of "between exchanges" is caught by the same comparison; what cannot be stitched says so."""
import json
import os
import random

from hypothesis import given, settings, strategies as st

import pytest
from capture_traffic import PAIRS, PROFILE, T0, write_traffic

from tetra_conformance.captures.replay import SerialReplay, replay_file
from tetra_conformance.captures.slices import NotStitched, plan_slices, replay_slice, stitch
from tetra_conformance.captures.writer import CaptureWriter


def as_json(report):
    return json.dumps(report.to_json(), sort_keys=True)


def sliced(path, cuts, timing=False):
    plan = plan_slices(str(path), cuts=cuts)
    assert plan is not None and plan.slices == len(set(cuts) | {0})
    results = [replay_slice(plan, k, PROFILE, timing=timing) for k in range(plan.slices)]
    random.Random(len(cuts)).shuffle(results)  # tasks end in any order
    return stitch(plan, results, timing=timing)


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    folder = tmp_path_factory.mktemp("slices")
    return [write_traffic(folder / f"c{s}.mcap", s) for s in range(3)]


@pytest.fixture(scope="module")
def whole_reports(captures):
    """Each capture's whole-file report, replayed once (the examples draw only the cuts)."""
    reports = {}

    def whole(which):
        if which not in reports:
            rep = replay_file(captures[which], PROFILE)
            assert len(rep.by_rule) >= 4  # a report that can differ
            reports[which] = as_json(rep)
        return reports[which]
    return whole


@settings(max_examples=int(os.environ.get("SLICE_EXAMPLES", 25)), deadline=None)
@given(which=st.integers(0, 2), data=st.data())
def test_slices_stitch_into_the_whole_file_report_over_random_cuts(captures, whole_reports, which, data):
    path = captures[which]
    n = len(plan_slices(str(path), cuts=[0, 1]).offsets)
    assert n >= 8, "the capture must have many chunks to cut"
    cuts = data.draw(st.lists(st.integers(1, n - 1), min_size=1, max_size=n - 1, unique=True))
    assert as_json(sliced(path, cuts)) == whole_reports(which)


def test_every_chunk_its_own_slice_with_latencies(captures):
    path = captures[0]
    n = len(plan_slices(str(path), cuts=[0, 1]).offsets)
    whole = replay_file(path, PROFILE, timing=True)
    got = sliced(path, list(range(1, n)), timing=True)
    assert as_json(got) == as_json(whole)
    assert sorted(got.latencies) == sorted(whole.latencies) and whole.latencies


def test_a_wrong_idea_of_between_exchanges_is_caught(tmp_path, monkeypatch):
    """Seeded fault: if "between exchanges" ignored a waiting request (and context), a request
    left unanswered just before a cut, with the link quiet past the cut, would vanish."""
    path = tmp_path / "pending.mcap"
    req, ans = PAIRS["drive"][0]
    t = T0
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: t,
                       chunk_size=64) as w:   # a chunk per message: a cut can fall in the quiet
        for i in range(2000):
            w.add("drive", "host_to_board", req, t)
            t += 3_000_000
            if i != 1000:
                w.add("drive", "board_to_host", ans, t)
            else:
                t += 500_000_000
                w.tick(force=True)   # the recorder's timer writes the request out
                t += 1_500_000_000   # unanswered, then quiet for longer than replay's window
            t += 1_000_000
    plan = plan_slices(str(path), cuts=[0, 1])
    # the first chunk after the quiet: the request's message is written before it
    first_chunk_after = next(c for c in range(len(plan.starts)) if plan.starts[c] > T0 + 5_900_000_000)
    whole = replay_file(path, PROFILE)
    assert whole.by_rule.get("unanswered") == 1
    assert as_json(sliced(path, [first_chunk_after])) == as_json(whole)
    monkeypatch.setattr(SerialReplay, "idle_key", lambda self: ())
    wrong = sliced(path, [first_chunk_after])
    assert as_json(wrong) != as_json(whole) and not wrong.by_rule.get("unanswered")


def test_what_cannot_be_stitched_says_why(captures, tmp_path):
    path = captures[1]
    plan = plan_slices(str(path), cuts=[0, 3, 6])
    results = [replay_slice(plan, k, PROFILE) for k in range(plan.slices)]
    with pytest.raises(NotStitched, match="missing"):
        stitch(plan, results[:2])
    results[1].links["drive"].entry = []   # as if slice 1 never came between exchanges
    with pytest.raises(NotStitched, match="no checkpoint shared by slices 0 and 1"):
        stitch(plan, results)
    # a chunk damaged inside the file: the slice says where, the whole-file replay reports it
    damaged = tmp_path / "damaged.mcap"
    data = bytearray(path.read_bytes())
    at = plan.offsets[4] + 40
    data[at:at + 16] = b"\x00" * 16
    damaged.write_bytes(bytes(data))
    dplan = plan_slices(str(damaged), cuts=[0, 3, 6])
    with pytest.raises(NotStitched, match="breaks at byte"):
        stitch(dplan, [replay_slice(dplan, k, PROFILE) for k in range(dplan.slices)])
    assert replay_file(damaged, PROFILE).stopped is not None
    # a capture whose recorder was killed has no summary: not cut, replayed whole
    cut_short = tmp_path / "killed.mcap"
    cut_short.write_bytes(path.read_bytes()[: plan.offsets[5]])
    assert plan_slices(str(cut_short)) is None


@pytest.mark.parametrize("starts_with_answer", [False, True])
def test_a_link_that_begins_inside_a_slice(tmp_path, starts_with_answer):
    """The power link first appears late in slice 1 (past what slice 0 reads on into). From a
    request, slice 1 owns it from its start; from an answer (which the whole-file replay calls
    unsolicited) it cannot, since a slice drops what comes before a link's first request: the
    stitch says so (and the cluster replays the file whole)."""
    path = tmp_path / "late-link.mcap"
    (dreq, dans), (preq, pans) = PAIRS["drive"][0], PAIRS["power"][0]
    t = T0
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: t,
                       chunk_size=2048) as w:
        for i in range(3000):
            w.add("drive", "host_to_board", dreq, t)
            t += 2_000_000
            w.add("drive", "board_to_host", dans, t)
            t += 1_000_000
            if i == 2500 and starts_with_answer:
                w.add("power", "board_to_host", pans, t)
                t += 2_000_000
            if i >= 2500:
                w.add("power", "host_to_board", preq, t)
                t += 2_000_000
                w.add("power", "board_to_host", pans, t)
                t += 1_000_000
    plan = plan_slices(str(path), cuts=[0, 1])
    cut = next(c for c in range(len(plan.starts)) if plan.starts[c] > T0 + 1400 * 3_000_000)
    whole = replay_file(path, PROFILE)
    assert bool(whole.by_rule.get("unsolicited-answer")) is starts_with_answer
    if starts_with_answer:
        with pytest.raises(NotStitched, match="power begins inside slice 1 with bytes before"):
            sliced(path, [cut])
    else:
        assert as_json(sliced(path, [cut])) == as_json(whole)
