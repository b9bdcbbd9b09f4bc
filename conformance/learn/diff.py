"""`profile diff A B`: every setting two profiles (named or files) disagree on, flattened to the
dotted keys a profile file uses, parameter tables entry by entry."""
from __future__ import annotations

TABLES = ("parameters", "conveyor_parameters")
SKIP = {"name", "base"}


def flatten(profile) -> dict:
    out = {}

    def walk(prefix, node):
        for k, v in node.items():
            key = f"{prefix}{k}"
            if not prefix and k in SKIP:
                continue
            if prefix.count(".") == 1 and k in TABLES:
                continue
            if isinstance(v, dict):
                walk(key + ".", v)
            else:
                out[key] = v
    walk("", profile.data)
    for board in ("power", "drive"):
        for table in TABLES:
            for pid, p in profile.table(board, table).items():
                out[f"{board}.{table}.{pid}"] = (f"{p.min}..{p.max}, default {p.default}"
                                                 + (", uncertain" if p.uncertain else ""))
    return out


def diff_profiles(a, b) -> list[dict]:
    fa, fb = flatten(a), flatten(b)
    rows = []
    for key in sorted(set(fa) | set(fb), key=_order):
        va, vb = fa.get(key), fb.get(key)
        if va == vb and isinstance(va, bool) == isinstance(vb, bool):
            continue
        kind = "added" if key not in fa else "removed" if key not in fb else "changed"
        row = {"setting": key, "kind": kind, "a": va, "b": vb}
        tags = _sources(key, va), _sources(key, vb)
        if any(tags):
            row["sources"] = {"a": tags[0], "b": tags[1]}
        rows.append(row)
    return rows


def _sources(key, value) -> str:
    """The source tags of a §8 reading ([host], [doc] ...), where spec/settings.py has them."""
    try:
        from tetra_conformance.spec.settings import BY_KEY
    except ImportError:
        return ""
    s = BY_KEY.get(key)
    alt = s.alternative(value) if s is not None and value is not None else None
    return alt.tags() if alt else ""


def _order(key):
    parts = key.split(".")
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts]
