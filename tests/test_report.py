"""`check --json` runs into `report --html`: the matrix, regressions, causes and case pages, read
back from the DOM a real browser (headless Chromium) renders from disk."""
import json
import re

import pytest

from tetra_conformance.conformance.cli import main
from tetra_conformance.conformance.runner import _restore, open_target
from tetra_conformance.spec import default_profile
from tetra_conformance.spec.procedures import Saved

from browser import Dom, dump_dom

CASES = ["DRV-AA-001", "DRV-CX-001", "DRV-FRM-002", "DRV-GEN-001"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The reference, the reference with late answers, the reference at the manual revision."""
    d = tmp_path_factory.mktemp("runs")
    # The faulty board is served with a 200 ms timeout, so it answers after 250 ms and is judged
    # by the default 100 ms: late by 150 ms, far more than a busy host stalls it (the stall
    # watch judges again what a stall could explain, so the correct runs need no slack)
    slow = d / "slow.toml"
    slow.write_text('name = "slow"\n[drive]\nresponse_timeout_ms = 200\n')
    only = [a for c in CASES for a in ("--case", c)]
    variants = [[], ["--fault", "late-answer", "--reference-profile", str(slow)],
                ["--revision", "manual", "--label", "bench board"]]
    paths = []
    for i, extra in enumerate(variants):
        p = d / f"run{i + 1}.json"
        main(["check", "drive", *only, *extra, "--json", str(p)])
        paths.append(p)
    return d, paths


@pytest.fixture(scope="module")
def site(runs):
    d, paths = runs
    rc = main(["report", *map(str, paths), "--html", str(d / "site"), "--json", str(d / "report.json"),
               "--junit", str(d / "report.xml")])
    return d / "site", rc, json.loads((d / "report.json").read_text())


def test_run_json_says_where_each_failure_came_from(runs):
    _, paths = runs
    faulty = {c["id"]: c for c in json.loads(paths[1].read_text())["cases"]}
    cx = faulty["DRV-CX-001"]["failure"]
    assert (cx["rule"], cx["step"], cx["command"], cx["frame"]) == ("late-answer", "setup", "DB", 0)
    frm = faulty["DRV-FRM-002"]["frames"][0]
    assert frm["sent"] == "02 41 41 03 03" and frm["pieces"] == [2, 3]  # both pieces of the split request
    meta = json.loads(paths[2].read_text())
    assert meta["label"] == "bench board" and meta["tool_version"] and meta["duration_s"] > 0


def test_matrix_marks_the_regressions_and_groups_the_causes(site):
    folder, rc, data = site
    assert rc == 1  # the faulty run regressed
    dom = Dom(dump_dom(folder / "index.html"))
    cells = dom.find("td", cls="v")
    assert len(cells) == 3 * len(CASES)
    regressed = {a["data-case"] for _, a, _ in cells if "regression" in a["class"].split()}
    assert regressed == {"DRV-AA-001", "DRV-CX-001", "DRV-FRM-002", "DRV-GEN-001"}
    assert all(a["data-run"] == "2" for _, a, _ in cells if "regression" in a["class"].split())
    assert "REGRESSION" in "".join(t for _, _, t in dom.find(cls="regmark"))
    groups = dom.find("div", cls="cause")
    # the board answers 50 ms after its 200 ms; a loaded machine adds to that, never takes away
    assert len(groups) == 1 and re.search(r"4 cases: answers arrive after ~2[5-9]\d ms", groups[0][2])
    assert "the profile allows 100 ms" in groups[0][2]
    assert data["runs"][1]["causes"][0]["rule"] == "late-answer"
    # every cell links to its case page
    links = [a["href"] for _, a, _ in dom.find("a") if "cases/" in a.get("href", "")]
    assert len(links) == 3 * len(CASES) + 4


def test_case_page_shows_the_late_exchange_highlighted(site):
    folder, _, _ = site
    dom = Dom(dump_dom(folder / "cases" / "run2" / "DRV-CX-001.html"))
    failing = dom.find("tr", cls="failing")
    assert failing and "02 44 42 30 30 03 05" in failing[0][2]
    assert "⟨STX⟩DB00⟨ETX⟩ 05" in failing[0][2] and "left=0" in failing[0][2]
    assert "02 30 03 33" in "".join(t for _, _, t in dom.find("td", cls="expected"))
    assert "within 100 ms" in "".join(t for _, _, t in dom.find("td", cls="expected"))
    assert [t for _, _, t in dom.find("span", cls="step")] == ["setup"]
    cause = dom.find("div", cls="cause")[-1][2]
    assert "setup" in cause and "DB" in cause and "late-answer" in cause
    split = Dom(dump_dom(folder / "cases" / "run2" / "DRV-FRM-002.html"))
    assert "02 41 | 41 03 03" in "".join(t for _, _, t in split.find("tr", cls="failing"))


def test_run_page_plots_response_times_against_the_limit(site):
    folder, _, _ = site
    dom = Dom(dump_dom(folder / "run2.html"))
    plots = dom.find("svg", cls="plot")
    assert len(plots) == 1 and "limit 100 ms" in plots[0][2]


def test_report_rejects_a_file_that_is_not_a_run(tmp_path, capsys):
    bad = tmp_path / "x.json"
    bad.write_text('{"files": []}')
    assert main(["report", str(bad)]) == 2
    assert "not a `tetra-conform check --json` report" in capsys.readouterr().err


def test_a_refused_restore_is_a_warning():
    profile = default_profile()
    with open_target("drive", "reference", profile, "manual") as (ctx, _):
        warnings = []
        # parameter 4 as if it had been 501 before the run: outside 50..500, the board refuses it
        _restore(ctx, {"saved": [Saved("XB", (4, 501), "XL", (4,), 501)], "params": None}, warnings)
    assert warnings and "XB4;501 was refused (0x32)" in warnings[0]


def test_a_case_page_warns_of_a_refused_restore_step(tmp_path):
    from tetra_conformance.conformance.report_site import case_page
    run = {"board": "drive", "revision": "manual", "cases": []}
    case = {"id": "DRV-X-001", "verdict": "pass", "detail": "ok", "frames": [
        {"sent": "02 42 45 30 3b 30 03 3f", "received": "02 32 03 31", "step": "restore", "command": "BE"},
        {"sent": "02 44 42 30 30 03 05", "received": "02 30 03 33", "step": "restore", "command": "DB"}]}
    page = tmp_path / "case.html"
    page.write_text(case_page(run, case, "run.html", "index.html"))
    dom = Dom(dump_dom(page))
    warn = dom.find("div", cls="warn")
    assert len(warn) == 1 and "Restore refused" in warn[0][2] and "0x32" in warn[0][2]
    assert len(dom.find("tr", cls="refused")) == 2  # the request row and the answer row of #1



def test_tool_version_is_read_from_the_first_dist_info_on_the_path(tmp_path, monkeypatch):
    # spec.tool_version reads the dist-info itself (importlib.metadata costs ~80 ms of a short
    # command's start): the first tetra_conformance-*.dist-info on sys.path, as importlib finds it
    from tetra_conformance.spec import tool_version as tv
    info = tmp_path / "tetra_conformance-9.9.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: tetra-conformance\nVersion: 9.9\n\nbody\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert tv.tool_version() == "9.9"


def test_tool_version_without_a_dist_info_asks_importlib_metadata(monkeypatch):
    from tetra_conformance.spec import tool_version as tv
    monkeypatch.setattr(tv, "DIST_PREFIX", "no-such-package-")
    monkeypatch.setattr("importlib.metadata.version", lambda name: "7.7")
    assert tv.tool_version() == "7.7"
    assert tv._metadata_version("/nonexistent/METADATA") is None


def test_xml_text_replaces_what_xml_cannot_hold():
    from tetra_conformance.conformance.xml_out import xml_text
    assert xml_text("a\x00b\ufffe\U0001F600") == "a\ufffdb\ufffd\U0001F600"
