"""The code's shape, as docs/architecture.md and CONTRIBUTING.md state it: small modules, short functions (or a
reason written at the top of a long one), and no import cycle between the package's modules."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "soundact"
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60
# what a long function's docstring says so that its length is a decision, not an accident
REASONS = ("one function on purpose", "long mostly for")


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def test_the_package_is_found():
    found = modules()
    assert len(found) > 100 and "soundact.policy" in found and "soundact.data.store" in found


def test_no_module_is_over_500_lines():
    long = {name: n for name, path in modules().items() if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them by job): {long}"


def long_functions_without_reason(source: str) -> list[tuple[str, int]]:
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            doc = (ast.get_docstring(node) or "").lower()
            if length > MAX_FUNCTION_LINES and not any(r in doc for r in REASONS):
                out.append((node.name, length))
    return out


def test_no_function_is_over_60_lines_without_a_reason():
    found = {name: bad for name, path in modules().items() if (bad := long_functions_without_reason(path.read_text()))}
    assert not found, f"functions over {MAX_FUNCTION_LINES} lines with no reason at their top: {found}"


def test_the_length_check_sees_a_long_function():
    body = "\n".join(f"    x{i} = {i}" for i in range(70))
    assert long_functions_without_reason(f"def f():\n{body}\n") == [("f", 71)]
    reasoned = f'def f():\n    """One function on purpose: a table."""\n{body}\n'
    assert long_functions_without_reason(reasoned) == []


def module_imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that ``name`` imports when it is imported (module level; deferred imports inside
    functions and ``TYPE_CHECKING`` blocks do not run then)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: set[str] = set()

    def visit(stmts):
        for node in stmts:
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                continue
            if isinstance(node, (ast.If, ast.Try)):
                visit(node.body)
                visit(getattr(node, "orelse", []))
                for h in getattr(node, "handlers", []):
                    visit(h.body)
                continue
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name in known)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                if mod in known:
                    out.add(mod)
                for a in node.names:  # `from . import x` where x is a module
                    if f"{mod}.{a.name}" in known:
                        out.add(f"{mod}.{a.name}")

    visit(tree.body)
    out.discard(name)
    return out


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := walk(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := walk(node)):
            return cycle
    return None


def test_no_import_cycle():
    found = modules()
    known = set(found)
    # a package imports its parent packages' __init__ first; those edges are Python's, not a cycle of ours
    graph = {name: {m for m in module_imports(name, path, known) if not name.startswith(m + ".")}
             for name, path in found.items()}
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph) or [])}"


def test_the_cycle_check_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
