"""The protocol reference printed from the grammar (`spec export`): the tables of PROTOCOL.md
§3-§6 with each row's source, for one revision. The README links a generated copy checked in
as spec/REFERENCE.md; a test fails when it is stale."""
from __future__ import annotations

import json

from .revisions import BY_NAME, LATEST
from .snapshot import snapshot


def export_json(revision=None) -> str:
    return json.dumps(snapshot(revision), indent=1, ensure_ascii=False) + "\n"


def _field(f, encoding=True):
    enc = f.get("encoding") or f.get("type", "")
    bits = [enc] if encoding else []
    if "width" in f and encoding:
        bits.append(f"{f['width']} {'bytes' if 'bit' in enc else 'chars'}")
    if "range" in f:
        bits.append(f"{f['range'][0]}..{f['range'][1]}")
    if "range_from" in f:
        bits.append(f["range_from"])
    if f.get("values"):
        bits.append(" or ".join(f"{v} {m}" for v, m in f["values"].items()))
    if f.get("unit"):
        bits.append(f["unit"])
    if f.get("optional"):
        bits.append("optional")
    if f.get("repeat"):
        bits.append("repeated")
    inner = ", ".join(b for b in bits if b)
    return f"`{f['name']}`" + (f" ({inner})" if inner else "")


def _response(r):
    kind = r.get("kind")
    if kind == "flag":
        return f"FLAG (OK {r['ok_flag']})"
    if kind == "flag+payload":
        extra = f", {r['payload_bytes']} bytes" if "payload_bytes" in r else ""
        return "FLAG + " + "; ".join(_field(f) for f in r["fields"]) + extra
    if kind == "binary":
        fields = r.get("fields", [])
        enc = fields[0].get("encoding", "") if fields else ""
        words = "; ".join(_field(f, encoding=False) for f in fields)
        return (f"binary, {r['words']} words ({enc}): {words}"
                + (f" ({r['count_note']})" if r.get("count_note") else ""))
    if kind == "bv":
        return f"16 bytes: " + "; ".join(_field(f) for f in r["fields"]) + f"; under E-stop `{r['estop_reply']}`"
    if kind == "tcp":
        if "variants" in r:
            return "; ".join(f"{v}: " + ", ".join(_field(f) for f in fs) for v, fs in r["variants"].items())
        return ", ".join(_field(f) for f in r.get("fields", [])) or "(no data fields)"
    if kind == "unframed text":
        return f"the text `{r.get('text', '').strip()}`"
    return kind or ""


def _esc(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def export_markdown(revision=None, profile=None) -> str:
    from . import default_profile
    from .framing import FLAG_MEANING
    snap = snapshot(revision)
    rev = snap["revision"]
    profile = profile or default_profile()
    cmds = snap["commands"]
    out = [f"# TETRA-DS V protocol reference, revision `{rev}`", "",
           "Generated from the grammar in `spec/` by `tetra-conform spec export --format markdown "
           f"--revision {rev}`; do not edit by hand (a test fails when this copy is stale). "
           "Sources in brackets, as PROTOCOL.md tags them.", "",
           f"Revision: {BY_NAME[rev].title} ({BY_NAME[rev].source})."
           + (f" Changes from `{BY_NAME[rev].base}` are listed at the end." if BY_NAME[rev].base else ""), "",
           "## §3 FLAG values", "", "| FLAG | meaning |", "|---|---|"]
    out += [f"| `0x{int(f):02X}` | {_esc(m)} |" for f, m in FLAG_MEANING.items()]
    sections = (("§4 Power sensor board", lambda d: d["board"] == "power" and not d.get("extension")),
                ("§4.2 Power board extension set (vendor host; answered by default, `[power] extensions = false` switches it off)",
                 lambda d: d["board"] == "power" and d.get("extension")),
                ("§5 Drive board", lambda d: d["board"] == "drive"))
    for title, keep in sections:
        out += ["", f"## {title}", "", "| code | title | request | response | rules | source |",
                "|---|---|---|---|---|---|"]
        for key, d in cmds.items():
            if d["board"] == "tcp" or not keep(d):
                continue
            rules = []
            if d.get("requires"):
                rules.append("needs " + ", ".join(d["requires"]))
            rules += d.get("constraints", [])
            if d.get("motion"):
                rules.append("moves the robot")
            if d.get("persistent"):
                rules.append("writes parameters")
            fields = "; ".join(_field(f) for f in d["request"].get("fields", [])) or "—"
            if d["request"].get("encoding", "ASCII") != "ASCII":
                fields = f"{d['request']['encoding']}: {fields}"
            out.append(f"| `{d['code']}` | {_esc(d['title'])}{' [?]' if d.get('uncertain') else ''} | "
                       f"{_esc(fields)} | {_esc(_response(d['response']))} | {_esc('; '.join(rules)) or '—'} | "
                       f"{_esc(d['section'])} [{_esc(d['source'])}] |")
    out += ["", "## §4.1 Power board parameters (default profile)", "", "| ID | name | min | max | default |",
            "|---|---|---|---|---|"]
    for pid, p in sorted(profile.table("power", "parameters").items()):
        out.append(f"| {pid} | {_esc(p.name)}{' [?]' if p.uncertain else ''} | {p.min} | {p.max} | {p.default} |")
    out += ["", "## §5 Drive board parameters (default profile)", "", "| ID | name | min | max | default |",
            "|---|---|---|---|---|"]
    for pid, p in sorted(profile.table("drive", "parameters").items()):
        out.append(f"| {pid} | {_esc(p.name)}{' [?]' if p.uncertain else ''} | {p.min} | {p.max} | {p.default} |")
    out += ["", "## §6 TCP/IP module (port 5100)", "",
            "`DS,LEN,MOD,CMD,PARAM...,XX`; responses `DS,LEN,CMD,DATA...,XX`; floats with three decimals.", "",
            "| command | MOD | title | parameters | response | source |", "|---|---|---|---|---|---|"]
    for key, d in cmds.items():
        if d["board"] != "tcp":
            continue
        params = ", ".join(_field(f) for f in d["request"].get("fields", [])) or "—"
        out.append(f"| `{d['code']}` | {d['mod']} | {_esc(d['title'])}{' (moves the robot)' if d.get('motion') else ''} | "
                   f"{_esc(params)} | {_esc(_response(d['response']))} | {_esc(d['section'])} [{_esc(d['source'])}] |")
    base = BY_NAME[rev].base
    if base:
        from .diff import diff
        out += ["", f"## Changes from `{base}`", "", "| change | class | detail |", "|---|---|---|"]
        for c in diff(snapshot(base), snap):
            out.append(f"| `{c.id}` | {c.klass} | {_esc(c.detail)} |")
    return "\n".join(out) + "\n"


def reference_path():
    from pathlib import Path
    return Path(__file__).with_name("REFERENCE.md")


REFERENCE_REVISION = LATEST
