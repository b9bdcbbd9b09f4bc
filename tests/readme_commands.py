"""The README's code blocks as the commands a newcomer copies, and how tests/test_readme.py runs
them.

The README says itself, in HTML comments a reader never sees, what a test must do differently
from a user, and why. A comment `<!-- readme-test: ... -->` holds one directive per line:

    skip TEXT: WHY                 lines holding TEXT are not run (hardware, a remote scheduler)
    as TEXT => NEW: WHY            TEXT becomes NEW before the line runs; NEW may name a board the
                                   test serves itself: {drive-pty}, {power-pty} (a reference board
                                   on a pty) or {tcp} (the reference TCP module, HOST:PORT)
    background TEXT: WHY           a server: started, left to print its first line, then stopped
                                   with Ctrl-C (SIGINT), which must end it with exit 0
    quick TEXT => NEW: WHY         like `as`, but only in the default (quick) mode; the long mode
                                   (README_TEST=full) runs the line as printed
    slow TEXT: WHY                 run in the long mode only
    save FILE                      (before a block) the block is a file the later blocks read
    script: WHY                    (before a block) its lines run as one shell script, as a user
                                   types them into one terminal (jobs started with `&`, files
                                   waited for); each line's exit code is still held to its comment
    continues: WHY                 (before a block) it goes on in the folder of the block before it
                                   (it reads what that block made): one test runs both, in order

TEXT ending in `$` matches only the end of a line (the line as it runs, its comment dropped):
`quick "check drive$" => ...` changes `tetra-conform check drive` and no longer line.
A comment with `global` after `readme-test` applies to every block; others to the next block.
A line's expected exit code is in its comment, `(exit 1)`; without one it is 0. Notation that is
not shell (`[--json]`: an optional argument) is dropped before running.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

FENCE = re.compile(r"^```(\w*)\s*$")
DIRECTIVE = re.compile(r"<!--\s*readme-test(\s+global)?:?\s*(.*?)-->", re.S)
EXIT = re.compile(r"\(exit (\d)\b")
OPTIONAL = re.compile(r"\s\[--[^\]]*\]")


@dataclass
class Rule:
    kind: str        # skip | as | background | quick | slow
    text: str
    new: str = ""
    why: str = ""

    def applies(self, line: str) -> bool:
        if self.text.endswith("$"):  # only where the line ends with it (`check drive$`)
            return line.endswith(self.text[:-1])
        return self.text in line

    def rewrite(self, line: str) -> str:
        if self.text.endswith("$"):
            return line[:len(line) - len(self.text) + 1] + self.new
        return line.replace(self.text, self.new)


@dataclass
class Block:
    lang: str
    lines: list[str]
    line_no: int                     # of the opening fence, 1-based
    rules: list[Rule] = field(default_factory=list)
    save_as: str | None = None
    script: str | None = None        # why it runs as one script, where it does
    continues: str | None = None     # why it runs on in the previous block's folder, where it does

    @property
    def name(self) -> str:
        first = next((c for c in self.lines if c.strip()), "")
        return f"L{self.line_no}:{first.strip()[:40]}"


@dataclass
class Command:
    text: str        # as it runs
    printed: str     # as the README prints it
    exit_code: int
    background: bool
    line_no: int


def parse_directives(body: str) -> tuple[list[Rule], str | None]:
    rules, save_as = [], None
    for raw in body.splitlines():
        line = raw.strip()
        if not line:
            continue
        kind, _, rest = line.partition(" ")
        if kind == "save":
            save_as = rest.strip()
            continue
        if kind in ("script:", "continues:"):
            rules.append(Rule(kind[:-1], "", "", rest.strip()))
            continue
        if kind not in ("skip", "as", "background", "quick", "slow"):
            raise ValueError(f"README directive {line!r}: unknown kind {kind!r}")
        what, _, why = rest.rpartition(": ")
        if not what:
            raise ValueError(f"README directive {line!r}: says no reason (`TEXT: WHY`)")
        text, new = (what.split(" => ", 1) + [""])[:2] if kind in ("as", "quick") else (what, "")
        rules.append(Rule(kind, _unquote(text), _unquote(new), why))
    return rules, save_as


def _unquote(s: str) -> str:
    s = s.strip()
    return s[1:-1] if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'`" else s


def global_rules(readme: Path) -> list[Rule]:
    text = readme.read_text(encoding="utf-8")
    return [r for m in DIRECTIVE.finditer(text) if m.group(1) for r in parse_directives(m.group(2))[0]]


def read_blocks(readme: Path) -> list[Block]:
    text = readme.read_text(encoding="utf-8")
    lines = text.splitlines()
    global_rules: list[Rule] = []
    pending: list[Rule] = []
    pending_save = None
    blocks = []
    # directives: where each comment ends, so the next fence after it picks it up
    marks = []
    for m in DIRECTIVE.finditer(text):
        rules, save = parse_directives(m.group(2))
        end_line = text.count("\n", 0, m.end()) + 1
        marks.append((end_line, bool(m.group(1)), rules, save))
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start = i
        body = []
        i += 1
        while i < len(lines) and not lines[i].startswith("```"):
            body.append(lines[i])
            i += 1
        i += 1
        for end_line, is_global, rules, save in [mk for mk in marks if mk[0] <= start + 1]:
            (global_rules if is_global else pending).extend(rules)
            pending_save = save or pending_save
        marks = [mk for mk in marks if mk[0] > start + 1]
        script = next((r.why for r in pending if r.kind == "script"), None)
        continues = next((r.why for r in pending if r.kind == "continues"), None)
        rules = [r for r in list(global_rules) + pending if r.kind not in ("script", "continues")]
        blocks.append(Block(m.group(1), body, start + 1, rules, pending_save, script, continues))
        pending, pending_save = [], None
    return blocks


def commands(block: Block, full: bool, used: set | None = None) -> list[tuple[Command | None, str]]:
    """(command, None) to run, or (None, why) for a line that is skipped, in README order.
    `used` collects the indices of the block's rules that changed or skipped a line."""
    used = set() if used is None else used
    out = []
    for k, line in enumerate(block.lines):
        printed = line.strip()
        if not printed or printed.startswith("#"):
            continue
        code, _, comment = _split_comment(printed)
        m = EXIT.search(comment)
        expected = int(m.group(1)) if m else 0
        run = OPTIONAL.sub("", code).strip()
        changed = set()
        for i, r in enumerate(block.rules):
            if (r.kind == "as" or (r.kind == "quick" and not full)) and r.applies(run):
                if r.rewrite(run) != run:
                    changed.add(i)
                run = r.rewrite(run)
        # a skip looks at the line as it would run: what an `as` stood in for is not skipped
        skip = next((r for r in block.rules if (r.kind == "skip" or (r.kind == "slow" and not full))
                     and r.applies(run)), None)
        if skip:
            used.add(block.rules.index(skip))
            out.append((None, f"{printed}: {skip.why}"))
            continue
        servers = {i for i, r in enumerate(block.rules) if r.kind == "background" and r.applies(run)}
        used.update(changed | servers)
        out.append((Command(run, printed, expected, bool(servers), block.line_no + 1 + k), None))
    return out


def _split_comment(line: str) -> tuple[str, str, str]:
    """A shell line and its trailing `# comment` (a `#` inside quotes is not one)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip(), "#", line[i + 1:]
    return line, "", ""


def sessions(blocks: list[Block]) -> list[list[Block]]:
    """The shell blocks, each with the blocks that continue it (`continues`), in README order."""
    out: list[list[Block]] = []
    for b in blocks:
        if b.lang not in ("sh", "bash"):
            continue
        if b.continues:
            if not out or out[-1][0].script:
                raise ValueError(f"README block at line {b.line_no} continues no shell block "
                                 f"that runs line by line")
            out[-1].append(b)
        else:
            out.append([b])
    return out
