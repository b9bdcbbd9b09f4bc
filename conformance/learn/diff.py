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
        rows.append({"setting": key, "kind": kind, "a": va, "b": vb})
    return rows


def _order(key):
    parts = key.split(".")
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts]
