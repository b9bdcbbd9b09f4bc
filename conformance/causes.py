"""Failures grouped by cause: one fault that fails 72 cases is one line ("72 cases: answers arrive
after ~150 ms, the profile allows 100 ms"), not 72 sentences. Reads check's JSON report.

Deaths of the target come first: a crash with a report is grouped by its crash site (the
sanitizer's error and the program's own frame: one line of code, one defect); a failure whose
case names the defect it shows (`Case.cause`) by that; another death by how the target went
away; the rest by rule and what the detail says."""
from __future__ import annotations

import re
from statistics import median

FAILED = ("fail", "non-strict")


def _failing_frame(case):
    f = case.get("failure") or {}
    i = f.get("frame")
    frames = case.get("frames") or []
    return frames[i] if i is not None and 0 <= i < len(frames) else None


def _generic(detail: str) -> str:
    """A case's detail without what differs from case to case: the command it names first,
    numbers, frame bytes."""
    text = re.sub(r"^[A-Za-z0-9]{2,8}: ", "", detail)
    text = re.sub(r"expected an? [A-Z][A-Z0-9]+ response", "expected the command's response", text)
    text = re.sub(r"b'[^']*'", "b'…'", text)   # the bytes that came back differ case to case
    text = re.sub(r"\(([0-9a-f]{2} ?)+\)", "(…)", text)
    text = re.sub(r"([0-9a-f]{2} ){2,}[0-9a-f]{2}", "…", text)
    return re.sub(r"\d+(\.\d+)?", "N", text)


def cause_key(case) -> tuple:
    f = case.get("failure") or {}
    if f.get("death") and f.get("crash_report"):
        return ("death", f["death"])
    if f.get("cause"):
        return ("cause", f["cause"])
    if f.get("death"):
        return ("death", f["death"])
    rule = f.get("rule") or "case-check"
    if rule in ("late-answer", "answer-in-pieces", "no-answer", "bad-lrc", "stray-bytes"):
        return (rule,)
    return (rule, _generic(case.get("detail", "")))


def _ms(values):
    return f"~{median(values):.0f} ms" if values else "?"


def describe(key, cases, limits) -> str:
    rule = key[0]
    if rule == "cause":
        return key[1]
    if rule == "death":
        return next(((c.get("failure") or {}).get("death_text") for c in cases
                     if (c.get("failure") or {}).get("death_text")), key[1])
    frames = [f for f in (_failing_frame(c) for c in cases) if f]
    timeout = limits.get("response_timeout_ms")
    if rule == "late-answer":
        firsts = [f["first_byte_ms"] for f in frames if f.get("first_byte_ms") is not None]
        allows = f"{timeout:g} ms" if isinstance(timeout, (int, float)) else "an unrecorded limit"
        return f"answers arrive after {_ms(firsts)}, the profile allows {allows}"
    if rule == "answer-in-pieces":
        gaps = [f["max_gap_ms"] for f in frames if f.get("max_gap_ms")]
        return (f"answers come in pieces {_ms(gaps)} apart, the inter-byte timeout is "
                f"{limits.get('inter_byte_timeout_ms') or 50:g} ms")
    if rule == "no-answer":
        return "requests get no answer"
    if rule == "bad-lrc":
        return "answers carry a wrong LRC"
    if rule == "stray-bytes":
        return "bytes outside any frame come with the answers"
    return f"{rule}: {key[1]}" if len(key) > 1 else rule


def group(run: dict) -> list[dict]:
    """Causes of one run's failures, largest first: {key, rule, text, cases, steps, commands}."""
    limits = run.get("limits") or {}
    groups: dict[tuple, list] = {}
    for c in run.get("cases", []):
        if c.get("verdict") in FAILED:
            groups.setdefault(cause_key(c), []).append(c)
    out = []
    for key, cases in groups.items():
        steps, commands = {}, {}
        for c in cases:
            f = c.get("failure") or {}
            steps[f.get("step") or "test"] = steps.get(f.get("step") or "test", 0) + 1
            if f.get("command"):
                commands[f["command"]] = commands.get(f["command"], 0) + 1
        n = len(cases)
        deaths = sum(1 for c in cases if (c.get("failure") or {}).get("death"))
        rule = key[0] if key[0] not in ("cause", "death") else \
            (cases[0].get("failure") or {}).get("rule") or "case-check"
        out.append({"key": "|".join(key), "rule": str(rule), "count": n, "deaths": deaths,
                    "death": key[0] == "death",
                    "summary": describe(key, cases, limits),
                    "text": f"{n} case{'s' if n != 1 else ''}: {describe(key, cases, limits)}",
                    "cases": [c["id"] for c in cases], "steps": steps, "commands": commands})
    # deaths first, then causes some case died of, then the rest; larger first
    out.sort(key=lambda g: (not g["death"], not g["deaths"], -g["count"], g["key"]))
    return out
