"""docs/architecture.md states the dependency order of the Rust crate and of the Python package;
this measures both from the tree (every import of a package module, a function's too; ``use crate::``
lines) and checks that the document says what the code does: every module listed once, at the layer
its imports give it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "python" / "semkp_rs"
DOC = ROOT / "docs" / "architecture.md"


def _python_modules() -> dict[str, Path]:
    """Module path as the document writes it (``evaluation/records.py``, a package as its
    ``__init__.py``) → file; ``__main__.py`` left out (it runs its package)."""
    return {str(f.relative_to(PACKAGE)): f for f in PACKAGE.rglob("*.py") if f.name != "__main__.py"}


def _python_imports(f: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules ``f`` imports anywhere — at module level, or inside a function (a lazy
    import still puts ``f`` above what it imports) — (``from semkp_rs.x import y`` is ``x/y.py``
    when that is a module, else ``x.py`` or the package ``x/__init__.py``). Third-party imports
    (torch, ray, … often lazy) are not the package's layering and are left out."""
    found = set()
    for node in ast.walk(ast.parse(f.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("semkp_rs"):
            names = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.startswith("semkp_rs")]
        for name in names:
            path = name.removeprefix("semkp_rs").lstrip(".").replace(".", "/")
            for rel in (f"{path}.py", f"{path}/__init__.py".lstrip("/")):
                if rel in modules:
                    found.add(rel)
                    break
    return found


def _layers(deps: dict[str, set[str]]) -> dict[str, int]:
    """Each module's layer: 1 + the highest layer it depends on (1 for none); a cycle fails."""
    layers: dict[str, int] = {}
    open_: list[str] = []

    def layer(m: str) -> int:
        if m not in layers:
            assert m not in open_, f"import cycle: {' -> '.join(open_[open_.index(m) :] + [m])}"
            open_.append(m)
            layers[m] = 1 + max((layer(d) for d in deps[m] if d != m), default=0)
            open_.pop()
        return layers[m]

    return {m: layer(m) for m in deps}


def _doc_layers(heading: str, pattern: str) -> dict[str, int]:
    """The numbered list after ``heading``'s "Dependency order" paragraph: module → its number."""
    text = DOC.read_text()
    part = text[text.index(heading) :]
    part = part[part.index("Dependency order") :]
    listed: dict[str, int] = {}
    number = None
    for line in part.splitlines()[1:]:
        m = re.match(r"(\d+)\. (.*)", line)
        if m:
            number, line = int(m.group(1)), m.group(2)
        elif number is None:
            continue  # the paragraph before the list
        elif not line.startswith("   "):
            break  # the list's end
        for name in re.findall(pattern, line):
            assert name not in listed, f"{name} is listed twice"
            listed[name] = number
    return listed


def test_the_python_dependency_order_is_the_imports():
    modules = _python_modules()
    deps = {m: _python_imports(f, modules) for m, f in modules.items()}
    measured = {m: n for m, n in _layers(deps).items() if not m.endswith("__init__.py")}
    listed = _doc_layers("## Python package", r"`([a-z0-9_/]+\.py)`")
    unlisted, unknown = sorted(set(measured) - set(listed)), sorted(set(listed) - set(measured))
    assert not unlisted and not unknown, f"not listed: {unlisted}; not modules: {unknown}"
    wrong = {m: (listed[m], measured[m]) for m in measured if listed[m] != measured[m]}
    assert not wrong, f"(listed, measured) layers: {wrong}"


def test_the_rust_dependency_order_is_the_uses():
    files = {f.name: f for f in (ROOT / "rust").glob("*.rs") if f.name != "lib.rs"}
    deps = {}
    for name, f in files.items():
        code = "\n".join(line for line in f.read_text().splitlines() if not line.lstrip().startswith("//"))
        used = {f"{m}.rs" for m in re.findall(r"crate::([a-z_]+)", code)}
        deps[name] = {d for d in used if d in files and d != name}
    measured = _layers(deps)
    listed = _doc_layers("## Data flow of a fit", r"`([a-z0-9_]+\.rs)`")
    assert set(listed) == set(measured)
    wrong = {m: (listed[m], measured[m]) for m in measured if listed[m] != measured[m]}
    assert not wrong, f"(listed, measured) layers: {wrong}"
