"""Shrinking: the smallest input that still fails the same way, by deletions only (so the
result is never longer than what it came from): whole pieces first, then byte ranges halving
down to single bytes, then pauses set to zero."""
from __future__ import annotations

from .inputs import FuzzInput


def shrink(inp: FuzzInput, still_fails, budget: int = 150) -> tuple[FuzzInput, int]:
    """-> (smallest failing input found, attempts used)."""
    tries = 0

    def attempt(chunks):
        nonlocal tries
        if tries >= budget or not chunks or not any(c for c, _ in chunks):
            return False
        tries += 1
        return still_fails(FuzzInput(inp.kind, tuple(chunks), inp.base, inp.notes))

    chunks = list(inp.chunks)
    # 1. whole pieces
    i = 0
    while i < len(chunks) and len(chunks) > 1:
        trial = chunks[:i] + chunks[i + 1:]
        if attempt(trial):
            chunks = trial
        else:
            i += 1
    # 2. byte ranges inside each piece, halving the range size
    for ci in range(len(chunks)):
        data, pause = chunks[ci]
        size = max(1, len(data) // 2)
        while size >= 1 and tries < budget:
            pos, changed = 0, False
            while pos < len(data) and tries < budget:
                cut = data[:pos] + data[pos + size:]
                trial = chunks[:ci] + [(cut, pause)] + chunks[ci + 1:]
                if cut and attempt(trial):
                    data, changed = cut, True
                    chunks = trial
                else:
                    pos += size
            if not changed:
                size //= 2
    # 3. pauses
    for ci in range(len(chunks)):
        data, pause = chunks[ci]
        if pause:
            trial = chunks[:ci] + [(data, 0.0)] + chunks[ci + 1:]
            if attempt(trial):
                chunks = trial
    return FuzzInput(inp.kind, tuple(chunks), inp.base, inp.notes), tries
