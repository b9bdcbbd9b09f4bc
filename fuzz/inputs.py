"""One fuzz input: what is written, piece by piece, with the pause after each piece."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class FuzzInput:
    kind: str                              # the generator's name for it: valid, bad-lrc, flip ...
    chunks: tuple[tuple[bytes, float], ...]  # (bytes, seconds to wait after writing them)
    base: str | None = None                # the command it was made from
    notes: tuple = field(default=())       # e.g. ("readback PO",) checks the oracle adds

    @property
    def data(self) -> bytes:
        return b"".join(c for c, _ in self.chunks)

    def __len__(self):
        return len(self.data)

    def to_json(self):
        return {"kind": self.kind, "base": self.base, "notes": list(self.notes),
                "chunks": [{"hex": c.hex(" "), "pause_s": round(p, 6)} for c, p in self.chunks]}

    @classmethod
    def from_json(cls, d):
        return cls(d["kind"], tuple((bytes.fromhex(c["hex"]), float(c["pause_s"])) for c in d["chunks"]),
                   d.get("base"), tuple(d.get("notes", ())))
