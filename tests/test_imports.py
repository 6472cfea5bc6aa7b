"""The project's import graph: no cycle, arrows one way (harness -> estimators/baselines ->
transport), application subpackages of transport/ leaning on the core, never on each other.

Every ``import`` statement counts, at module level or inside a function: a lazy import still ties
two modules together (it only moves the failure to run time)."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("transport", "estimators", "baselines", "harness")
#: Packages that must not import the harness (their results are types of transport/).
BELOW_HARNESS = ("transport", "estimators", "baselines")


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> list[str]:
    """Absolute names an ``from ... import ...`` statement refers to (a module, or a module's
    submodules when the names are submodules)."""
    if node.level:
        base = module.split(".") if is_pkg else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    return [target] + [f"{target}.{a.name}" for a in node.names]


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, set[str]]:
    """``{module: {project modules it imports}}`` over every ``.py`` file of ``packages``."""
    files = {_module_name(p, root): p for pkg in packages for p in (root / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        out: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = _resolve(mod, is_pkg, node)
            else:
                continue
            for name in names:
                # the longest project module that is a prefix of the imported name
                while name and name not in files:
                    name = name.rpartition(".")[0]
                if name and name != mod:
                    out.add(name)
        graph[mod] = out
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def layer_errors(graph: dict[str, set[str]]) -> list[str]:
    """Imports against the layering: transport/estimators/baselines importing harness, transport
    importing estimators/baselines, one application subpackage of transport importing another."""
    errors = []
    for mod, deps in sorted(graph.items()):
        top = mod.split(".")[0]
        for dep in sorted(deps):
            dtop = dep.split(".")[0]
            if top in BELOW_HARNESS and dtop == "harness":
                errors.append(f"{mod} imports {dep}: nothing below the harness imports it")
            if top == "transport" and dtop in ("estimators", "baselines"):
                errors.append(f"{mod} imports {dep}: the transport core imports no method")
            m_parts, d_parts = mod.split("."), dep.split(".")
            if (top == dtop == "transport" and len(m_parts) > 2 and len(d_parts) > 2
                    and m_parts[1] != d_parts[1]):
                errors.append(f"{mod} imports {dep}: application subpackages lean on the core, "
                              f"never on each other")
    return errors


def test01_no_import_cycle():
    found = cycles(import_graph())
    assert not found, f"import cycles: {found}"


def test02_imports_run_one_way():
    errors = layer_errors(import_graph())
    assert not errors, "\n".join(errors)


def test03_checks_see_a_cycle_and_a_wrong_arrow(tmp_path):
    """Negative twins: a two-module cycle made by a lazy import, an estimator importing the
    harness and one transport subpackage importing another are each found."""
    for pkg in ("transport", "transport/spectral", "transport/path_reuse", "estimators",
                "harness"):
        (tmp_path / pkg).mkdir(parents=True, exist_ok=True)
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "harness" / "runner.py").write_text("from . import refs\n")
    (tmp_path / "harness" / "refs.py").write_text("def f():\n    from .runner import x\n")
    (tmp_path / "estimators" / "e.py").write_text("import harness.runner\n")
    (tmp_path / "transport" / "spectral" / "tracer.py").write_text(
        "from ..path_reuse import gather\n")
    (tmp_path / "transport" / "path_reuse" / "gather.py").write_text("from .. import core\n")
    (tmp_path / "transport" / "core.py").write_text("")
    graph = import_graph(tmp_path, ("transport", "estimators", "harness"))
    assert cycles(graph) == [["harness.refs", "harness.runner"]]
    errors = layer_errors(graph)
    assert any("estimators.e imports harness.runner" in e for e in errors)
    assert any("transport.spectral.tracer imports transport.path_reuse.gather" in e
               for e in errors)
    assert not any("gather imports transport.core" in e for e in errors)


#: Packages held to the size rule (the others follow as their re-layout lands).
SIZE_CHECKED = ("harness",)
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 1000, 120


def size_errors(root: Path = ROOT, packages=SIZE_CHECKED) -> list[str]:
    """Modules over MAX_MODULE_LINES lines and functions over MAX_FUNCTION_LINES lines."""
    out = []
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            text = path.read_text()
            rel = path.relative_to(root)
            if text.count("\n") > MAX_MODULE_LINES:
                out.append(f"{rel}: {text.count(chr(10))} lines")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > MAX_FUNCTION_LINES:
                        out.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    return out


def test04_module_and_function_sizes(tmp_path):
    assert not size_errors(), size_errors()
    # Negative twin: a 121-line function is reported.
    (tmp_path / "harness").mkdir()
    (tmp_path / "harness" / "big.py").write_text("def f():\n" + "    x = 1\n" * 120)
    assert size_errors(tmp_path) == ["harness/big.py:1 f: 121 lines"]
