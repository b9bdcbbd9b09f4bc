"""Outside spec/ nothing spells the protocol's bytes: no FLAG literal (0x30-0x36), no STX/ETX
constant or byte, no TCP marker (`,XX`, `DS,`, NAK, KILL's text), no reply written out as
bytes. They are asked of spec (spec.framing, spec.exchange, spec.tcp_stream, spec.procedures).

The check reads tokens, so prose (comments, docstrings, case titles such as "refused with
0x32") is free to name them."""
from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("conformance", "fuzz", "captures", "tetra_conformance")
FLAG_NUMBERS = {0x30, 0x31, 0x32, 0x33, 0x34, 0x35, 0x36}
BYTE_LIMITS = {0x2FFF}                       # the framing's longest binary reply: spec.stream
MARKER_TEXT = re.compile(r",XX|^DS,|MAPPING / NAV MODE EXIT")       # in any literal
BYTES_MARKER = re.compile(r"^NAK$|^DS,|,XX")                          # in a byte literal
REPLY_HEX = re.compile(r"^\s*02\s*3[0-6]\s*03\s*3[0-6]\s*$|^02 ?[0-9a-f]{2}.* ?03 ?[0-9a-f]{2}$", re.I)
FRAME_NAMES = {"STX", "ETX", "STX_B", "ETX_B", "TERMINATOR", "END_MARKER", "START_MARKER"}


def sources():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def offences(path: Path) -> list[str]:
    text = path.read_text()
    out = []
    tokens = list(tokenize.generate_tokens(io.StringIO(text).readline))
    for i, tok in enumerate(tokens):
        where = f"{path.relative_to(ROOT)}:{tok.start[0]}"
        if tok.type == tokenize.NUMBER:
            try:
                v = int(tok.string, 0)
            except ValueError:
                continue
            if tok.string.lower().startswith("0x") and v in FLAG_NUMBERS | BYTE_LIMITS:
                out.append(f"{where}: the literal {tok.string} (a FLAG or framing limit: ask spec)")
        elif tok.type == tokenize.STRING:
            try:
                value = ast.literal_eval(tok.string)
            except (ValueError, SyntaxError):
                continue  # an f-string: its pieces are checked as they are built
            if isinstance(value, bytes):
                if b"\x02" in value or b"\x03" in value:
                    out.append(f"{where}: STX/ETX in a byte literal {tok.string[:30]}")
                value = value.decode("latin-1")
                if BYTES_MARKER.search(value):
                    out.append(f"{where}: a TCP marker in a byte literal {tok.string[:40]}")
                    continue
            elif _is_docstring(tokens, i):
                continue
            elif REPLY_HEX.search(value.replace(" ", "")) and _called(tokens, i, "fromhex"):
                out.append(f"{where}: a frame written out as hex {tok.string[:40]}")
                continue
            if isinstance(value, str) and MARKER_TEXT.search(value):
                out.append(f"{where}: a TCP marker or written-out reply in {tok.string[:40]}")
    for line, name in _defined(text):
        out.append(f"{path.relative_to(ROOT)}:{line}: defines {name} (spec.framing has it)")
    return out


def _defined(text):
    """(line, name) where a FRAME_NAMES name is assigned. Only an assignment defines one: an
    import of it from spec, or passing it to a call, is the use the rule asks for."""
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign, ast.NamedExpr)):
            targets = [node.target]
        else:
            continue
        for t in targets:
            for n in ast.walk(t):
                name = n.id if isinstance(n, ast.Name) else n.attr if isinstance(n, ast.Attribute) else None
                if name in FRAME_NAMES:
                    yield n.lineno, name


def _called(tokens, i, name):
    return i >= 2 and tokens[i - 1].string == "(" and tokens[i - 2].string == name


def _is_docstring(tokens, i):
    prev = next((t for t in reversed(tokens[:i]) if t.type not in
                 (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.COMMENT)), None)
    return prev is None or prev.string in (":",) or prev.type == tokenize.ENCODING


# Code merged while spec.exchange landed still spells these out (their owners' work in
# progress): a ratchet, not a licence. A file may not gain one, and each number only goes down.
KNOWN: dict[str, int] = {}


def test_no_protocol_literal_outside_spec():
    over = []
    for p in sources():
        found = offences(p)
        if len(found) > KNOWN.get(str(p.relative_to(ROOT)), 0):
            over += found
    assert not over, "\n".join(over)


def test_the_check_catches_each_kind(tmp_path):
    bad = {"x = 0x32\n": "0x32", 'STX = b"\\x02"\n': "STX", 'm = b",XX"\n': "marker",
           'r = bytes.fromhex("02 32 03 31")\n': "reply", 'n = b"NAK"\n': "nak", "n = 0x2FFF\n": "limit",
           "STX, ETX = 2, 3\n": "STX", "self.END_MARKER = m\n": "marker"}
    for src in bad:
        p = ROOT / "captures" / "_probe_offence.py"
        try:
            p.write_text(src)
            assert offences(p), src
        finally:
            p.unlink()
    p = ROOT / "captures" / "_probe_offence.py"
    try:
        p.write_text('"""A docstring may say ,XX and NAK."""\n# 0x32 in a comment\nt = "refused with 0x32"\n'
                     "from tetra_conformance.spec.tcp_module import END_MARKER, NAK\n"
                     "i = b.find(END_MARKER, 0)\n")
        assert not offences(p)
    finally:
        p.unlink()
