"""What a program said as it died, read for the two things a vendor needs: the error line and the
first stack frame in the program's own source (file:line, function).

Read: AddressSanitizer, LeakSanitizer and ThreadSanitizer (`==PID==ERROR: ...` then `#N 0x... in
FUNC FILE:LINE` frames), UndefinedBehaviorSanitizer (`FILE:LINE:COL: runtime error: ...`), a Rust
panic (`thread 'main' panicked at FILE:LINE:COL:`, and its backtrace when RUST_BACKTRACE is
set), a Python traceback and a faulthandler dump (`Fatal Python error: Segmentation fault`).

A frame is the program's own when it is not the sanitizer's runtime, the C library, the Rust
standard library or the Python standard library: those are where an error is noticed, not where
the bug is. Where no frame names a source line (a binary built without -g, no symbolizer), the
report still gives the error line and says the frames were not symbolized.
"""
from __future__ import annotations

import os
import re
import sysconfig
from dataclasses import dataclass

_SAN_ERROR = re.compile(r"==\d+==\s*ERROR: (\w+Sanitizer): (.*)")
_SAN_WARNING = re.compile(r"WARNING: (ThreadSanitizer): (.*?)(?: \(pid=\d+\))?$")
_SAN_FRAME = re.compile(r"^\s*#\d+ 0x[0-9a-f]+ in (\S+) (\S+?):(\d+)(?::\d+)?\s*$")
_SAN_FRAME_ANY = re.compile(r"^\s*#\d+ 0x[0-9a-f]+ (?:in (\S+) )?\(?(\S+?)\)?\s*$")
_UBSAN = re.compile(r"^(\S+?):(\d+):\d+: runtime error: (.*)$")
_RUST_PANIC = re.compile(r"thread '([^']*)'(?: \(\d+\))? panicked at (?:'(.*)', )?(\S+?):(\d+):\d+:?$")
_RUST_FRAME = re.compile(r"^\s*\d+: (\S+)")
_RUST_AT = re.compile(r"^\s+at (\S+?):(\d+)(?::\d+)?$")
_PY_TRACEBACK = "Traceback (most recent call last):"
_PY_FRAME = re.compile(r'^\s*File "([^"]+)", line (\d+), in (\S+)')
_PY_FATAL = re.compile(r"^Fatal Python error: (.*)$")
_PY_DUMP_FRAME = re.compile(r'^\s*File "([^"]+)", line (\d+) in (\S+)')
_PY_ERROR = re.compile(r"^(\w[\w.]*(?:Error|Exception|Exit|Interrupt|Warning)\b.*|\w[\w.]*: .*)$")

# where an error is noticed, not where the bug is
_NOT_OWN_C = ("../../../../src/libsanitizer", "/libsanitizer/", "../sysdeps/", "../csu/",
              "/usr/include/", "/usr/lib/", "/lib/x86_64-linux-gnu/", "/lib64/", "/build/glibc",
              "libc.so", "libstdc++", "libasan", "libubsan", "libtsan", "liblsan", "libgcc")
_NOT_OWN_C_FUNCS = re.compile(r"^(__interceptor_|__asan_|__ubsan_|__sanitizer|__lsan_|__tsan_|"
                              r"__libc_start|_start$|__GI_|__interceptor|operator new|operator delete|"
                              r"malloc$|calloc$|realloc$|free$)")
_RUST_STD = ("/rustc/", "/.cargo/registry/", "library/std/", "library/core/", "library/alloc/")


@dataclass(frozen=True)
class CrashReport:
    kind: str                  # AddressSanitizer, UndefinedBehaviorSanitizer, Rust panic, Python ...
    error: str                 # the error, as the program said it (without addresses and pids)
    file: str | None = None    # the first frame in the program's own source
    line: int | None = None
    function: str | None = None
    symbolized: bool = True    # False: frames named no source line (no -g, no symbolizer)

    @property
    def where(self) -> str:
        if self.file is None:
            return "" if self.symbolized else "frames not symbolized (build with -g; install llvm-symbolizer)"
        at = f"{os.path.basename(self.file)}:{self.line}"
        return f"{at} in {self.function}" if self.function else at

    @property
    def site(self) -> str:
        """One defect, one site: the program's own frame (two errors a sanitizer names at one
        line are one bug), or where no frame names a line, the kind of error."""
        if self.file is not None:
            return f"{self.kind} at {self.where}"
        return f"{self.kind}: {self.error_kind}"

    @property
    def error_kind(self) -> str:
        """The error without what differs from input to input (addresses, sizes, values)."""
        if self.kind == "UndefinedBehaviorSanitizer" or self.kind == "Python traceback":
            return self.error.split(":")[0].strip()
        if self.kind.endswith("Sanitizer"):
            head = re.split(r":| on (?:unknown )?address| on 0x| of size| at pc| \(", self.error)[0]
            return re.sub(r"0x[0-9a-f]+|\d+", "N", head).strip()
        return re.sub(r"\d+", "N", self.error)

    def __str__(self):
        where = self.where
        sanitizer = self.kind.endswith("Sanitizer") and self.kind != "UndefinedBehaviorSanitizer"
        error = self.error_kind if sanitizer else self.error[:160]   # (addresses are noise)
        return f"{self.kind}: {error}" + (f" at {where}" if where else "")

    def to_json(self) -> dict:
        return {"kind": self.kind, "error": self.error, "file": self.file, "line": self.line,
                "function": self.function, "site": self.site, "text": str(self)}


def read_crash_report(text: str) -> CrashReport | None:
    """The first crash report in `text` (a program's stderr), or None when it holds none."""
    found = _first(text.splitlines())
    return found[1] if found else None


def report_excerpt(text: str, lines: int = 60) -> str:
    """What a person reads of a dying program's output: from just before its crash report
    (a sanitizer's shadow-byte legend after it can be longer than the report), else its end."""
    all_lines = text.splitlines()
    found = _first(all_lines)
    if found is None:
        return "\n".join(all_lines[-lines:])
    start = max(0, found[0] - 3)
    return "\n".join(all_lines[start:start + lines])


def _first(lines):
    found = [r for r in (reader(lines) for reader in
                         (_sanitizer, _ubsan, _rust, _python_fatal, _python_traceback)) if r]
    return min(found, key=lambda r: r[0]) if found else None   # the one said first


def _own_c(func, path) -> bool:
    return not (any(p in path for p in _NOT_OWN_C) or _NOT_OWN_C_FUNCS.match(func or ""))


def _sanitizer(lines):
    for i, line in enumerate(lines):
        m = _SAN_ERROR.search(line) or _SAN_WARNING.search(line)
        if not m:
            continue
        kind, error = m.group(1), m.group(2).strip()
        if kind == "LeakSanitizer":
            error = "detected memory leaks"
        symbolized = False
        for frame in lines[i + 1:i + 200]:
            f = _SAN_FRAME.match(frame)
            if f:
                symbolized = True
                if _own_c(f.group(1), f.group(2)):
                    return i, CrashReport(kind, error, f.group(2), int(f.group(3)), f.group(1))
            elif frame.startswith("SUMMARY:"):
                break
        return i, CrashReport(kind, error, symbolized=symbolized)
    return None


def _ubsan(lines):
    for i, line in enumerate(lines):
        m = _UBSAN.match(line.strip())
        if m:
            return i, CrashReport("UndefinedBehaviorSanitizer", m.group(3).strip(), m.group(1),
                                  int(m.group(2)))
    return None


def _rust(lines):
    for i, line in enumerate(lines):
        m = _RUST_PANIC.search(line.strip())
        if not m:
            continue
        message = m.group(2) or (lines[i + 1].strip() if i + 1 < len(lines) else "")
        path, lineno = m.group(3), int(m.group(4))
        func = None
        # the backtrace (RUST_BACKTRACE=1): the first frame in the program's own source
        frame_name = None
        for b in lines[i + 1:i + 400]:
            f, at = _RUST_FRAME.match(b), _RUST_AT.match(b)
            if f and not at:
                frame_name = f.group(1)
            elif at and frame_name and not any(s in at.group(1) for s in _RUST_STD):
                path, lineno, func = at.group(1), int(at.group(2)), frame_name
                break
        if func is None and any(s in path for s in _RUST_STD):
            path, lineno = None, None   # the panic was raised inside the standard library
        return i, CrashReport("Rust panic", message, path, lineno, func)
    return None


def _python_stdlib():
    paths = {sysconfig.get_paths().get(k) for k in ("stdlib", "platstdlib")}
    return tuple(p for p in paths if p)


_PY_LIB = re.compile(r"/lib/python3\.\d+/")   # another interpreter's standard library


def _own_py(path) -> bool:
    if path.startswith("<"):
        return path in ("<string>", "<stdin>")
    if "site-packages" in path or "dist-packages" in path:
        return True   # an installed program is its own source (ours is, installed)
    return not (path.startswith(_python_stdlib()) or _PY_LIB.search(path))


def _python_traceback(lines):
    start = max((i for i, line in enumerate(lines) if line.strip() == _PY_TRACEBACK), default=None)
    if start is None:
        return None
    frames, error = [], None
    for line in lines[start + 1:]:
        f = _PY_FRAME.match(line)
        if f:
            frames.append((f.group(1), int(f.group(2)), f.group(3)))
        elif line and not line.startswith(" ") and _PY_ERROR.match(line):
            error = line.strip()
            break
    if error is None:
        return None
    own = [f for f in frames if _own_py(f[0])]   # most recent call last: the last own frame
    file, lineno, func = own[-1] if own else (None, None, None)
    return start, CrashReport("Python traceback", error, file, lineno, func)


def _python_fatal(lines):
    for i, line in enumerate(lines):
        m = _PY_FATAL.match(line.strip())
        if not m:
            continue
        for frame in lines[i + 1:i + 200]:   # most recent call first: the first own frame
            f = _PY_DUMP_FRAME.match(frame)
            if f and _own_py(f.group(1)):
                return i, CrashReport("Fatal Python error", m.group(1).strip(), f.group(1),
                                      int(f.group(2)), f.group(3))
        return i, CrashReport("Fatal Python error", m.group(1).strip())
    return None
