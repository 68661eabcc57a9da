"""The package layering: the harness (i2pbench) imports no matcher module, and no module-level
import circle exists in either package (a circle makes import order matter and hides the layers)."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = {"i2pbench": REPO / "i2pbench", "i2pbench_matchers": REPO / "matchers"}


def _module_name(pkg: str, root: Path, path: Path) -> str:
    parts = [pkg, *path.relative_to(root).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(pkg: str, root: Path, path: Path, top_level_only: bool) -> set[str]:
    """Modules of our packages that ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    here = _module_name(pkg, root, path)
    package = here if path.name == "__init__.py" else here.rsplit(".", 1)[0]
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}   # `from . import x` names a module
    return {m for m in out if m.split(".")[0] in PACKAGES}


def _graph(top_level_only: bool) -> dict[str, set[str]]:
    modules = {_module_name(pkg, root, p): (pkg, root, p) for pkg, root in PACKAGES.items() for p in root.rglob("*.py")}
    return {name: {m for m in _imports(*where, top_level_only) if m in modules and m != name}
            for name, where in modules.items()}


def test_the_harness_imports_no_matcher_module():
    graph = _graph(top_level_only=False)   # lazy imports inside functions count too
    bad = {m: sorted(d for d in deps if d.startswith("i2pbench_matchers")) for m, deps in graph.items()
           if m.startswith("i2pbench.")}
    assert not {m: d for m, d in bad.items() if d}, "the registry (entry points) is the only way in"


def _assert_acyclic(graph: dict[str, set[str]]) -> None:
    """Depth-first search; raises naming the first circle found."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for dep in graph[node]:
            if state.get(dep) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(dep):] + [dep]))
            if dep not in state:
                visit(dep)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def test_no_module_level_import_circle():
    _assert_acyclic(_graph(top_level_only=True))


def test_the_checks_see_a_circle_and_a_matcher_import(tmp_path, monkeypatch):
    """The two checks above can fail: a tiny package with a circle and a harness -> matcher import."""
    (tmp_path / "i2pbench").mkdir()
    (tmp_path / "i2pbench" / "__init__.py").write_text("")
    (tmp_path / "i2pbench" / "a.py").write_text("from .b import x\n")
    (tmp_path / "i2pbench" / "b.py").write_text("from .a import y\ndef f():\n    import i2pbench_matchers.m\n")
    (tmp_path / "matchers").mkdir()
    (tmp_path / "matchers" / "__init__.py").write_text("")
    (tmp_path / "matchers" / "m.py").write_text("")
    monkeypatch.setitem(PACKAGES, "i2pbench", tmp_path / "i2pbench")
    monkeypatch.setitem(PACKAGES, "i2pbench_matchers", tmp_path / "matchers")
    import pytest

    with pytest.raises(AssertionError, match="import circle: i2pbench.a -> i2pbench.b -> i2pbench.a"):
        test_no_module_level_import_circle()
    with pytest.raises(AssertionError, match="registry"):
        test_the_harness_imports_no_matcher_module()


def test_no_import_circle_in_the_harness_even_inside_functions():
    """The harness's modules form a hierarchy even counting imports made inside functions (compare
    and report once imported each other that way, which the module-level check cannot see)."""
    graph = {m: {d for d in deps if d.startswith("i2pbench.")} for m, deps in _graph(top_level_only=False).items()
             if m.startswith("i2pbench.")}
    # the command line imports everything and nothing imports it; a module importing its own
    # package (`from . import x` inside i2pbench.datasets) is not a circle between modules
    graph = {m: {d for d in deps if d in graph and d != "i2pbench.cli" and not m.startswith(d + ".")}
             for m, deps in graph.items() if m != "i2pbench.cli"}
    _assert_acyclic(graph)


def test_the_function_level_check_sees_a_circle_made_inside_functions(tmp_path, monkeypatch):
    import pytest

    (tmp_path / "i2pbench").mkdir()
    (tmp_path / "i2pbench" / "__init__.py").write_text("")
    (tmp_path / "i2pbench" / "compare.py").write_text("def f():\n    from .report import x\n")
    (tmp_path / "i2pbench" / "report.py").write_text("def g():\n    from .compare import y\n")
    monkeypatch.setitem(PACKAGES, "i2pbench", tmp_path / "i2pbench")
    test_no_module_level_import_circle()          # invisible at module level
    with pytest.raises(AssertionError, match="import circle: i2pbench.compare -> i2pbench.report -> i2pbench.compare"):
        test_no_import_circle_in_the_harness_even_inside_functions()
