"""The protocol's revisions, as data. Every command declaration names the revisions it belongs
to (`revisions=`); a revision that changes a command declares it again for that revision.
A device profile names the revision it speaks (`revision = "..."`). To add a revision: add a
row here, then declare what it adds or changes (the tests' `spec diff` checks show the result).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Revision:
    name: str
    title: str
    source: str
    base: str | None  # the revision this one changes


REVISIONS = (
    Revision("manual", "The vendor manual (TETRA-DS V control protocol, OCR in seeds/)",
             "PROTOCOL.md §1-§6 [doc]", None),
    Revision("2024-01-25", "The vendor's TCP/IP module revision of 2024-01-25: LDL, MDL, JOG, MM, "
             "and what DOC's modes mean", "PROTOCOL.md §6 [rev240125]", "manual"),
)

BY_NAME = {r.name: r for r in REVISIONS}
NAMES = tuple(r.name for r in REVISIONS)
LATEST = NAMES[-1]
