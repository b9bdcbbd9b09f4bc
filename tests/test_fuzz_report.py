"""`fuzz --html`: the findings, findings against executions and the commands × mutation kinds
heatmap, read back from the DOM headless Chromium renders."""
from tetra_conformance.conformance.cli import main

from browser import Dom, dump_dom


def test_fuzz_page_plots_findings_and_the_heatmap(tmp_path):
    page = tmp_path / "fuzz.html"
    rc = main(["fuzz", "drive", "--target", "model", "--cases", "400", "--fault", "no-range-checks",
               "--findings", str(tmp_path / "f"), "--html", str(page)])
    assert rc == 1
    dom = Dom(dump_dom(page))
    plots = {a["data-plot"]: text for _, a, text in dom.find("svg", cls="plot")}
    assert set(plots) == {"findings against executions", "commands × mutation kinds tried"}
    assert "BE" in plots["commands × mutation kinds tried"] and "bad-lrc" in plots["commands × mutation kinds tried"]
    assert "wrong-answer" in "".join(t for _, _, t in dom.find("code"))
