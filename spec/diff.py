"""What changed between two snapshots of the grammar (spec/snapshot.py), each change
classified for the two sides of the wire:

- compatible-for-clients: deployed host software keeps working (a command or an optional
  trailing field added, a response range narrowed);
- compatible-for-devices: deployed firmware keeps conforming, though strict clients need an
  update (a response range widened);
- breaking: a command removed, a field whose encoding or position changed, a request range
  narrowed (old clients send what is now refused) or widened (old devices' validators refuse
  what clients may now send), a response that gained or lost fields, a FLAG rule changed, a
  command that stopped (or started) answering, a rule of use (requires, constraints) changed;
- no-wire-change: titles, notes, sources (only with docs=True).

Every change has a stable id, `<command>.<where>:<what>`, which an approval file names.
"""
from __future__ import annotations

from dataclasses import dataclass

COMPAT_CLIENTS = "compatible-for-clients"
COMPAT_DEVICES = "compatible-for-devices"
BREAKING = "breaking"
DOCS = "no-wire-change"
CLASSES = (BREAKING, COMPAT_CLIENTS, COMPAT_DEVICES, DOCS)

DOC_KEYS = ("title", "section", "source", "notes", "uncertain", "motion", "persistent", "extension")


@dataclass
class Change:
    id: str
    klass: str
    command: str
    what: str
    detail: str
    approved: str | None = None   # the approval's reason, when an approval file names it

    def to_json(self):
        return {"id": self.id, "class": self.klass, "command": self.command, "what": self.what,
                "detail": self.detail, **({"approved": self.approved} if self.approved else {})}


def diff(a: dict, b: dict, docs: bool = False) -> list[Change]:
    ca, cb = a["commands"], b["commands"]
    out: list[Change] = []
    for key in sorted(set(ca) | set(cb)):
        if key not in ca:
            out.append(Change(f"{key}:added", COMPAT_CLIENTS, key, "command added",
                              f"{key} ({cb[key].get('title', '')}) is new: clients may use it, "
                              f"devices of this revision must answer it"))
        elif key not in cb:
            out.append(Change(f"{key}:removed", BREAKING, key, "command removed",
                              f"{key} ({ca[key].get('title', '')}) is gone: clients that send it break"))
        else:
            out += _command(key, ca[key], cb[key], docs)
    return out


def _command(key, a, b, docs):
    out = []
    if a.get("mod") != b.get("mod"):
        out.append(Change(f"{key}.mod:changed", BREAKING, key, "MOD changed",
                          f"MOD {a.get('mod')} -> {b.get('mod')}"))
    ra, rb = a.get("request", {}), b.get("request", {})
    if ra.get("encoding") != rb.get("encoding"):
        out.append(Change(f"{key}.request:encoding-changed", BREAKING, key, "request encoding changed",
                          f"{ra.get('encoding')} -> {rb.get('encoding')}"))
    out += _fields(key, "request", ra.get("fields", []), rb.get("fields", []))
    out += _response(key, a.get("response", {}), b.get("response", {}))
    for rule in ("requires", "constraints"):
        if a.get(rule, []) != b.get(rule, []):
            out.append(Change(f"{key}.{rule}:changed", BREAKING, key, f"{rule} changed",
                              f"{a.get(rule, [])} -> {b.get(rule, [])}: what a client must do first, "
                              f"or what a device refuses, is different"))
    if docs:
        for k in DOC_KEYS:
            if a.get(k) != b.get(k):
                out.append(Change(f"{key}.{k}:changed", DOCS, key, f"{k} changed",
                                  f"{a.get(k)!r} -> {b.get(k)!r}"))
    return out


def _rng(f):
    return tuple(f["range"]) if "range" in f else None


def _enc(f):
    return {k: f.get(k) for k in ("encoding", "type", "width", "range_from", "repeat")}


def _fields(key, where, fa, fb, response=False):
    out = []
    names_a = {}
    for i, f in enumerate(fa):  # name -> first position: a dict, not list.index (big files)
        names_a.setdefault(f["name"], i)
    for i in range(max(len(fa), len(fb))):
        x = fa[i] if i < len(fa) else None
        y = fb[i] if i < len(fb) else None
        if x is None:
            if not response and y.get("optional"):
                out.append(Change(f"{key}.{where}.{y['name']}:optional-field-added", COMPAT_CLIENTS, key,
                                  "optional field added",
                                  f"{where} field {i + 1} '{y['name']}' may follow: old clients leave "
                                  f"it off and are still understood"))
            else:
                out.append(Change(f"{key}.{where}.{y['name']}:field-added", BREAKING, key,
                                  f"{where} gained a field",
                                  f"{where} field {i + 1} '{y['name']}' is new and required"))
            continue
        if y is None:
            out.append(Change(f"{key}.{where}.{x['name']}:field-removed", BREAKING, key,
                              f"{where} lost a field", f"{where} field {i + 1} '{x['name']}' is gone"))
            continue
        fid = f"{key}.{where}.{y['name']}"
        if x["name"] != y["name"]:
            if y["name"] in names_a:
                out.append(Change(f"{fid}:position-changed", BREAKING, key, "field position changed",
                                  f"'{y['name']}' moved to {where} field {i + 1} (was "
                                  f"{names_a[y['name']] + 1})"))
                continue
            out.append(Change(f"{fid}:renamed", DOCS, key, "field renamed",
                              f"{where} field {i + 1} '{x['name']}' is now '{y['name']}'"))
        if _enc(x) != _enc(y):
            out.append(Change(f"{fid}:encoding-changed", BREAKING, key, "field encoding changed",
                              f"{where} field '{y['name']}': {_enc(x)} -> {_enc(y)}"))
        r1, r2 = _rng(x), _rng(y)
        if r1 != r2:
            out.append(_range_change(fid, key, where, y["name"], r1, r2, response))
        if x.get("values") != y.get("values"):
            out.append(_values_change(fid, key, where, y["name"], x.get("values"), y.get("values")))
        if bool(x.get("optional")) != bool(y.get("optional")):
            now_optional = bool(y.get("optional"))
            out.append(Change(f"{fid}:{'now-optional' if now_optional else 'now-required'}",
                              COMPAT_CLIENTS if now_optional and not response else BREAKING, key,
                              "field optionality changed",
                              f"'{y['name']}' is {'optional' if now_optional else 'required'} now"))
    return out


def _values_change(fid, key, where, name, va, vb):
    """A field whose values gained their meaning (the manual names DOC's mode, 2024-01-25 says
    what 1 and 11 are): clients of the older revision could send nothing it defined, so naming
    the values takes nothing from them. Dropping or changing named values breaks their users."""
    if not va:
        return Change(f"{fid}:values-defined", COMPAT_CLIENTS, key, "values defined",
                      f"{where} field '{name}' now names its values: "
                      + ", ".join(f"{v} {m}" for v, m in vb.items()))
    return Change(f"{fid}:values-changed", BREAKING, key, "values changed",
                  f"{where} field '{name}': {dict(va)} -> {dict(vb or {})}")


def _range_change(fid, key, where, name, r1, r2, response):
    if r1 is None or r2 is None:
        kind = "range-added" if r1 is None else "range-removed"
        narrowed = r1 is None
    else:
        narrowed = r2[0] >= r1[0] and r2[1] <= r1[1]
        widened = r2[0] <= r1[0] and r2[1] >= r1[1]
        kind = "range-narrowed" if narrowed else "range-widened" if widened else "range-moved"
        if kind == "range-moved":
            return Change(f"{fid}:{kind}", BREAKING, key, "range changed",
                          f"{where} field '{name}': {list(r1)} -> {list(r2)}")
    if response:
        # a device sends within the range: narrower is what old clients accept already; wider
        # is what old devices already satisfy (strict clients must widen their checks)
        klass = COMPAT_CLIENTS if narrowed else COMPAT_DEVICES
        why = ("old clients accept every value it allows" if narrowed else
               "deployed devices already send within it; strict clients must accept more")
    else:
        klass = BREAKING
        why = ("old clients may send what devices now refuse" if narrowed
               else "old devices' validators refuse what clients may now send")
    return Change(f"{fid}:{kind}", klass, key, kind.replace("-", " "),
                  f"{where} field '{name}': {list(r1) if r1 else 'any'} -> {list(r2) if r2 else 'any'}: {why}")


def _response(key, a, b):
    out = []
    ka, kb = a.get("kind"), b.get("kind")
    if ka != kb:
        stopped = kb == "no answer"
        started = ka == "no answer"
        what = "stopped answering" if stopped else "started answering" if started else "response shape changed"
        out.append(Change(f"{key}.response:{what.replace(' ', '-')}", BREAKING, key, what,
                          f"response {ka} -> {kb}"))
        return out
    for k, label in (("ok_flag", "FLAG rule"), ("words", "word count"), ("bytes", "length"),
                     ("payload_bytes", "payload length"), ("estop_reply", "E-stop answer"),
                     ("text", "text")):
        if a.get(k) != b.get(k):
            out.append(Change(f"{key}.response.{k}:changed", BREAKING, key, f"response {label} changed",
                              f"{a.get(k)} -> {b.get(k)}"))
    if "variants" in a or "variants" in b:
        va, vb = a.get("variants", {}), b.get("variants", {})
        for v in sorted(set(va) | set(vb)):
            out += _fields(key, f"response[{v}]", va.get(v, []), vb.get(v, []), response=True)
    else:
        out += _fields(key, "response", a.get("fields", []), b.get("fields", []), response=True)
    return out


# --- approvals -----------------------------------------------------------------------------------

class ApprovalError(ValueError):
    pass


def load_approvals(path) -> dict[str, str]:
    """An approval file (TOML): [[approve]] entries, each `change = "<id>"` and `why = "..."`."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib
    try:
        with open(path, "rb") as fh:
            data = tomllib.loads(fh.read(MAX_APPROVAL_BYTES + 1).decode("utf-8"))
    except FileNotFoundError:
        raise ApprovalError(f"{path}: no such approval file") from None
    except OSError as exc:
        raise ApprovalError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ApprovalError(f"{path}: not valid TOML: byte {exc.start} is not UTF-8") from None
    except (ValueError, RecursionError) as exc:  # TOMLDecodeError; a number past 4300 digits
        raise ApprovalError(f"{path}: not valid TOML: {str(exc)[:200] or 'nested too deep'}") from None
    entries = data.get("approve", [])
    if not isinstance(entries, list):
        raise ApprovalError(f"{path}: approve: expected [[approve]] tables, got {_short(entries)}")
    out = {}
    for i, entry in enumerate(entries, 1):
        where = f"{path}: approve[{i - 1}] (approval {i})"
        if not isinstance(entry, dict):
            raise ApprovalError(f"{where}: expected a table (change = \"<id>\", why = \"...\"), "
                                f"got {_short(entry)}")
        change, why = entry.get("change"), entry.get("why", "")
        if not isinstance(change, str) or not change.strip():
            raise ApprovalError(f"{where}.change: names no change: expected a string "
                                f"(change = \"<id>\"), got {_short(change)}")
        if not isinstance(why, str):
            raise ApprovalError(f"{where}.why: expected a string (why = \"...\"), got {_short(why)}")
        if not why.strip():
            raise ApprovalError(f"{where} ({_short(change)}) says not why (why = \"...\")")
        out[change] = why.strip()
    return out


MAX_APPROVAL_BYTES = 4 * 1024 * 1024


def _short(v):
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def apply_approvals(changes, approvals):
    """Marks approved changes; returns the approval ids that matched nothing (stale)."""
    used = set()
    for c in changes:
        if c.id in approvals:
            c.approved = approvals[c.id]
            used.add(c.id)
    return sorted(set(approvals) - used)


def unapproved_breaks(changes):
    return [c for c in changes if c.klass == BREAKING and not c.approved]
