"""The package's import graph, read from the code's own imports (an AST scan), has no
circles; and the tests import the package, never ``studies/``."""

import ast
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "psfhv_opt"


def _modules(root: Path) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package ``__init__``)."""
    out = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST):
    """Every import statement of a module, at any depth (a function's deferred import
    counts: it is still a dependency), except under ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the package modules it imports. ``from a import b`` points at the module
    ``a.b`` when there is one, else at ``a``; ``import a.b.c`` at the deepest module of
    the package it names."""
    modules = _modules(root)

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, (path, is_package) in modules.items():
        here = name if is_package else name.rpartition(".")[0]
        targets = set()
        for node in _imports(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets |= {resolve(alias.name) for alias in node.names}
                continue
            base = node.module or ""
            if node.level:
                anchor = here
                for _ in range(node.level - 1):
                    anchor = anchor.rpartition(".")[0]
                base = f"{anchor}.{base}" if base else anchor
            for alias in node.names:
                full = f"{base}.{alias.name}"
                targets.add(full if full in modules else resolve(base))
        graph[name] = {t for t in targets if t is not None and t != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[frozenset]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_scan_finds_a_circle_it_is_shown(tmp_path):
    package = tmp_path / PACKAGE
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from psfhv_opt.sub import b\n")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "b.py").write_text("def f():\n    from .. import a\n")
    (package / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from psfhv_opt import a\n"
    )
    graph = import_graph(tmp_path)
    assert graph["psfhv_opt.a"] == {"psfhv_opt.sub.b"}
    assert graph["psfhv_opt.sub.b"] == {"psfhv_opt.a"}
    assert graph["psfhv_opt.c"] == set()
    assert circles(graph) == [frozenset({"psfhv_opt.a", "psfhv_opt.sub.b"})]


def test_the_package_has_no_import_circles():
    found = sorted(sorted(c) for c in circles(import_graph()))
    assert not found, f"import circles: {found}"


def _loads_a_study(tree: ast.AST) -> bool:
    """An import of ``studies``, or ``sys.path``/``spec_from_file_location``/``run_path``
    pointed at it (a study may still be *run*, as a subprocess)."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
            )
            if any(n == "studies" or n.startswith("studies.") for n in names):
                return True
        if isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            on_path = isinstance(func, ast.Attribute) and ast.unparse(func.value) == "sys.path"
            if (on_path and name in ("insert", "append")) or name in (
                "spec_from_file_location",
                "run_path",
            ):
                if any(
                    isinstance(c, ast.Constant) and c.value == "studies"
                    for arg in node.args
                    for c in ast.walk(arg)
                ):
                    return True
    return False


def test_the_scan_sees_a_study_import():
    assert _loads_a_study(ast.parse('sys.path.insert(0, str(ROOT / "studies"))'))
    assert _loads_a_study(ast.parse("from studies import table3"))
    assert not _loads_a_study(ast.parse('subprocess.run([sys.executable, ROOT / "studies"])'))


def test_the_tests_do_not_import_studies():
    loading = sorted(
        path.name
        for path in (ROOT / "tests").rglob("*.py")
        if _loads_a_study(ast.parse(path.read_text()))
    )
    assert not loading, f"test files that load a study module (run it as a script): {loading}"
