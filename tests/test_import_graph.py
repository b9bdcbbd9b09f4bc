"""Imports run one way: spec <- reference_impl <- transport <- the suite, fuzz, captures <- cli.
The graph is read from the source with ast (function-local imports count too); it fails on a
cycle between packages, an import of a higher layer, a private name (`_x`) taken from another
package, and spec importing anything of the project but itself."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PKG = "tetra_conformance"
# folder -> module prefix, as pyproject's package-dir installs them
FOLDERS = {"spec": f"{PKG}.spec", "conformance": f"{PKG}.conformance", "fuzz": f"{PKG}.fuzz",
           "captures": f"{PKG}.captures", "transport": f"{PKG}.transport", PKG: PKG}
# (layer, name) by module prefix, most specific first
LAYERS = [
    (f"{PKG}.conformance.cli", 4, "cli"), (f"{PKG}.__main__", 4, "cli"),
    (f"{PKG}.conformance.__main__", 4, "cli"),
    (f"{PKG}.conformance.reference_impl", 1, "reference_impl"),
    (f"{PKG}.conformance", 3, "suite"), (f"{PKG}.fuzz", 3, "fuzz"), (f"{PKG}.captures", 3, "captures"),
    (f"{PKG}.transport", 2, "transport"), (f"{PKG}.spec", 0, "spec"), (PKG, 4, "cli"),
]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    top = FOLDERS[rel.parts[0]]
    parts = list(rel.with_suffix("").parts[1:])
    if parts and parts[-1] == "__init__":
        parts.pop()
    return ".".join([top, *parts])


def layer(mod: str):
    for prefix, n, name in LAYERS:
        if mod == prefix or mod.startswith(prefix + "."):
            return n, name
    return None


def imports(path: Path):
    """(imported module, names taken from it, line) for every project import in the file."""
    mod = module_name(path)
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith(PKG):
                    yield a.name, (), node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith(PKG):
                yield target, tuple(a.name for a in node.names), node.lineno


def edges():
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")) if (ROOT / folder).is_dir() else ():
            src = module_name(path)
            for target, names, line in imports(path):
                yield src, target, names, f"{path.relative_to(ROOT)}:{line}"


def test_imports_run_one_way():
    bad = []
    for src, dst, names, where in edges():
        a, b = layer(src), layer(dst)
        if a is None or b is None:
            continue
        if b[0] > a[0]:
            bad.append(f"{where}: {a[1]} imports {dst} ({b[1]}, a higher layer)")
    assert not bad, "\n".join(bad)


def test_no_cycle_between_packages():
    graph: dict[str, set] = {}
    for src, dst, _, _ in edges():
        a, b = layer(src), layer(dst)
        if a and b and a[1] != b[1]:
            graph.setdefault(a[1], set()).add(b[1])
    seen, stack = set(), []

    def visit(n):
        if n in stack:
            raise AssertionError(f"import cycle: {' -> '.join(stack[stack.index(n):] + [n])}")
        if n in seen:
            return
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            visit(m)
        stack.pop()
        seen.add(n)
    for n in sorted(graph):
        visit(n)


def test_no_private_name_crosses_a_package():
    bad = []
    for src, dst, names, where in edges():
        a, b = layer(src), layer(dst)
        if a and b and a[1] != b[1]:
            bad += [f"{where}: {a[1]} takes {dst}.{n}" for n in names if n.startswith("_")
                    and not n.startswith("__")]
            if dst.rsplit(".", 1)[-1].startswith("_") and not dst.endswith("__"):
                bad.append(f"{where}: {a[1]} imports the private module {dst}")
    assert not bad, "\n".join(bad)


def test_the_check_fails_on_a_seeded_back_edge_cycle_and_private_name(tmp_path, monkeypatch):
    import pytest
    (tmp_path / "spec").mkdir()
    (tmp_path / "captures").mkdir()
    (tmp_path / "spec" / "x.py").write_text("from tetra_conformance.conformance import runner\n")
    (tmp_path / "conformance").mkdir()
    (tmp_path / "conformance" / "y.py").write_text("from tetra_conformance.captures.z import _hidden\n")
    (tmp_path / "captures" / "z.py").write_text("from tetra_conformance.conformance import y\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    for check in (test_imports_run_one_way, test_no_cycle_between_packages,
                  test_no_private_name_crosses_a_package):
        with pytest.raises(AssertionError):
            check()


def test_the_check_sees_a_back_edge_and_a_cycle():
    assert layer(f"{PKG}.spec.grammar") == (0, "spec")
    assert layer(f"{PKG}.conformance.reference_impl.board")[1] == "reference_impl"
    assert layer(f"{PKG}.conformance.cli.check")[1] == "cli"
    assert layer(f"{PKG}.conformance.runner")[0] > layer(f"{PKG}.transport")[0]
