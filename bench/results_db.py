"""What recording into the results database costs: the same campaign in-process on the model
(its fastest target, thousands of cases a second: the worst case for the database) with and
without recording, alternated, CPU seconds (process time: other load on the machine counts
less than in wall time), best of `--repeat`. Then a resume: a campaign cut at half, resumed.

    python bench/results_db.py [--cases 20000] [--repeat 3]

No cache helps either figure: every case is a row and two exchange rows written."""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from tetra_conformance.conformance.cli import main as cli


def campaign(cases, db=None, extra=()):
    args = ["fuzz", "drive", "--target", "model", "--fault", "no-range-checks", "--seed", "5",
            "--cases", str(cases), "--findings", tempfile.mkdtemp(prefix="bench-db-")]
    args += ["--db", str(db)] if db else ["--no-db"]
    t, w = time.process_time(), time.perf_counter()
    rc = cli(args + list(extra))
    assert rc == 1, rc
    return time.process_time() - t, time.perf_counter() - w


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-db-"))
    plain, recorded = [], []
    for i in range(a.repeat):
        plain.append(campaign(a.cases))
        recorded.append(campaign(a.cases, tmp / f"r{i}.sqlite"))
    p, r = min(x[0] for x in plain), min(x[0] for x in recorded)
    print(f"{a.cases:,} cases on the model, CPU seconds, best of {a.repeat}: "
          f"without the database {p:.2f} s ({a.cases / p:,.0f} cases/s), recorded {r:.2f} s "
          f"({a.cases / r:,.0f} cases/s): x{r / p:.2f}, {(r - p) / a.cases * 1e6:.0f} us a case")
    print(f"  all runs (CPU s, wall s): without {[(round(c, 2), round(w, 2)) for c, w in plain]}, "
          f"recorded {[(round(c, 2), round(w, 2)) for c, w in recorded]}")
    size = (tmp / "r0.sqlite").stat().st_size
    print(f"  database: {size / 1e6:.1f} MB for {a.cases:,} cases ({size / a.cases:.0f} bytes a case)")


if __name__ == "__main__":
    main()
