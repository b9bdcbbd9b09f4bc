"""Protocol coverage of a check run, a fuzz campaign and captures: commands, fields, range edges,
answer FLAGs and faults, read from the grammar."""
import json
from pathlib import Path

from tetra_conformance.conformance.cli import main

SAMPLES = Path(__file__).resolve().parent.parent / "captures" / "samples"


def test_a_check_run_covers_the_edges_its_cases_sent(tmp_path, capsys):
    run, late, cov = tmp_path / "r.json", tmp_path / "late.json", tmp_path / "c.json"
    main(["check", "drive", "--case", "DRV-BE-00", "--json", str(run)])
    main(["check", "drive", "--case", "DRV-GEN", "--fault", "late-answer", "--json", str(late)])
    assert main(["coverage", str(run), str(late), "--json", str(cov)]) == 0
    data = json.loads(cov.read_text())
    be = data["commands"]["BE"]
    assert be["fields"]["left"]["edges"] == {"min": True, "max": True, "below": False, "above": True}
    assert {"0x30", "0x31", "0x32"} <= set(be["answers"])  # accepted, bad LRC/syntax, out of range
    assert data["faults"]["late-answer"] and not data["faults"]["split-answer"]
    assert "AA" in data["not_exercised"] and data["commands"]["AA"]["requests"] == 0
    out = capsys.readouterr().out
    assert "commands " in out and "not exercised: AA" in out


def test_captures_cover_what_they_hold():
    from tetra_conformance.conformance.coverage import from_capture
    from tetra_conformance.captures.replay import replay_file
    from tetra_conformance.spec import default_profile
    every = from_capture(SAMPLES / "drive-every-command.mcap").to_json()
    held = set(replay_file(SAMPLES / "drive-every-command.mcap", default_profile()).frames)
    assert {c for c, e in every["commands"].items() if e["requests"]} == held and len(held) >= 14
    manual = from_capture(SAMPLES / "power-manual-examples.mcap").to_json()
    assert manual["not_exercised"] and manual["totals"]["commands"][0] < manual["totals"]["commands"][1]


def test_a_fuzz_campaign_reports_its_coverage(tmp_path):
    js = tmp_path / "f.json"
    assert main(["fuzz", "power", "--target", "model", "--cases", "300", "--coverage", "--json", str(js),
                 "--findings", str(tmp_path / "f")]) == 0
    cov = json.loads(js.read_text())["coverage"]
    assert cov["totals"]["commands"][0] >= 10 and cov["totals"]["malformed_requests"] > 0
    assert "0x31" in cov["answer_outcomes"]


def test_a_cut_capture_gives_no_coverage_but_an_error(tmp_path, capsys):
    sample = Path(__file__).resolve().parents[1] / "captures" / "samples" / "drive-every-command.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sample.read_bytes()[:len(sample.read_bytes()) // 2])
    assert main(["coverage", str(cut)]) == 2
    err = capsys.readouterr().err
    assert "read stopped at byte" in err and "cut.mcap" in err and "Traceback" not in err
