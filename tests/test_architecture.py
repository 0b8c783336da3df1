"""The package's shape, as docs/architecture.md draws it, kept by the tests.

- The layer contract in ``pyproject.toml`` (``[tool.importlinter]``): each
  layer imports only the layers below it. ``lint-imports`` checks it.
- No import cycles anywhere in ``calibfit``, function-level imports included
  (grimp, import-linter's graph library, sees both).
- Modules a reader can hold: none over :data:`MAX_MODULE_LINES` lines.
- A function-level import is there to keep ``calibfit --help`` fast and says
  so: a comment on its line or the line above.
"""

from __future__ import annotations

import ast
import contextlib
import io
from pathlib import Path

import grimp
import pytest
from importlinter import cli as importlinter_cli

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE = REPO_ROOT / "calibfit"
#: The style guide's "a few hundred lines", the redesign issue's ~500.
MAX_MODULE_LINES = 500
LAYERS = ("cli", "app", "outputs", "checks", "fit", "windows", "io", "core")


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def test_layer_contract_holds(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO_ROOT)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = importlinter_cli.lint_imports(no_cache=True, no_logo=True)
    assert status == 0, out.getvalue()


def test_every_module_lives_in_a_layer() -> None:
    stray = [p.relative_to(PACKAGE).as_posix() for p in _modules()
             if p.parent == PACKAGE and p.name != "__init__.py"]
    assert not stray, f"modules outside the layers {LAYERS}: {stray}"
    packages = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages == set(LAYERS)


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.find_modules_directly_imported_by(v):
            if not w.startswith("calibfit"):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for m in sorted(graph.modules):
        if m.startswith("calibfit") and m not in index:
            visit(m)
    return found


def test_no_import_cycles() -> None:
    graph = grimp.build_graph("calibfit", include_external_packages=False)
    assert _cycles(graph) == []


def test_cycle_finder_finds_a_cycle() -> None:
    graph = grimp.ImportGraph()
    for m in ("calibfit.a", "calibfit.b", "calibfit.c"):
        graph.add_module(m)
    graph.add_import(importer="calibfit.a", imported="calibfit.b")
    graph.add_import(importer="calibfit.b", imported="calibfit.a")
    graph.add_import(importer="calibfit.b", imported="calibfit.c")
    assert _cycles(graph) == [["calibfit.a", "calibfit.b"]]


def test_modules_a_reader_can_hold() -> None:
    long = {p.relative_to(PACKAGE).as_posix(): n for p in _modules()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def _function_imports(path: Path) -> list[tuple[int, str]]:
    """(line, source) of every import statement inside a function of ``path``."""
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    out = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for sub in ast.walk(node):
                if isinstance(sub, ast.Import | ast.ImportFrom):
                    out.append((sub.lineno, lines[sub.lineno - 1]))
    return out


def test_function_level_imports_say_why() -> None:
    silent = []
    for p in _modules():
        lines = p.read_text(encoding="utf-8").splitlines()
        for lineno, src in _function_imports(p):
            above = lines[lineno - 2].strip() if lineno >= 2 else ""
            if "#" not in src and not above.startswith("#"):
                silent.append(f"{p.relative_to(REPO_ROOT)}:{lineno}: {src.strip()}")
    assert not silent, "function-level imports without a reason:\n" + "\n".join(sorted(silent))
