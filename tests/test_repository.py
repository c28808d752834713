"""The repository as a product: the README's Python runs, its size, the library's layering (no import
cycle, no private name of another module, no function-local import of the library), and no trace of work
logs in the tree."""

import ast
import re
import subprocess
import sys

from conftest import ROOT

PACKAGE = ROOT / "wavejax"


def _modules() -> dict[str, ast.Module]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        out[name] = ast.parse(path.read_text(), str(path))
    return out


def _imports(name: str, tree: ast.Module):
    """(import node, imported wavejax module, the names taken from it) of a module."""
    del name
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("wavejax"):
            yield node, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("wavejax"):
                    yield node, a.name, []


def _graph():
    mods = _modules()
    graph = {m: set() for m in mods}
    for name, tree in mods.items():
        for _, module, names in _imports(name, tree):
            for n in names:  # "from wavejax import tasks" names a module
                if f"{module}.{n}" in mods:
                    graph[name].add(f"{module}.{n}")
            if module in mods and not any(f"{module}.{n}" in mods for n in names):
                graph[name].add(module)
    return mods, graph


def test_the_library_has_no_import_cycle():
    """A lower module never imports a higher one (a package's __init__ may import its own submodules)."""
    _, graph = _graph()
    state: dict[str, int] = {}

    def visit(m, path):
        if state.get(m) == 1:
            cycle = path[path.index(m):] + [m]
            # a package importing its own submodules, which import the package's siblings, is no cycle
            if not all(a.startswith(b + ".") or b.startswith(a + ".") or a == b for a, b in zip(cycle, cycle[1:])):
                raise AssertionError(f"import cycle: {' -> '.join(cycle)}")
            return
        if state.get(m) == 2:
            return
        state[m] = 1
        for n in sorted(graph[m]):
            visit(n, path + [m])
        state[m] = 2

    for m in sorted(graph):
        visit(m, [])
    assert set(state) == set(graph) and all(v == 2 for v in state.values())  # every module visited, none open


def test_no_module_imports_another_modules_private_names_or_imports_the_library_inside_a_function():
    mods = _modules()
    for name, tree in mods.items():
        functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
        inside = {id(n) for f in functions for n in ast.walk(f)}
        for node, module, names in _imports(name, tree):
            assert id(node) not in inside, f"{name}: imports {module} inside a function"
            private = [n for n in names if n.startswith("_")]
            assert not private, f"{name}: imports private {private} from {module}"
        for node in ast.walk(tree):  # module._name
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and isinstance(node.value, ast.Name) and node.value.id in {m.rsplit(".", 1)[-1] for m in mods}
                    and node.value.id != name.rsplit(".", 1)[-1] and not name.endswith("physics.mjx")):
                raise AssertionError(f"{name}: reads {node.value.id}.{node.attr}")


def test_only_the_mjx_adapter_reads_mjx_internals():
    for path in PACKAGE.rglob("*.py"):
        if path.name == "mjx.py" and path.parent.name == "physics":
            continue
        text = path.read_text()
        assert "._impl" not in text and "mjx._src" not in text, path


def test_the_readme_is_short_and_its_python_runs():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) <= 12 * 1024
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert blocks
    run = subprocess.run([sys.executable, "-c", "\n".join(blocks)], capture_output=True, text=True, timeout=600,
                         cwd=ROOT)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip(), "the README's snippet prints what it did"


def test_no_file_is_a_work_log():
    """No tracked folder is named after a work round, and no line cites one or a removed notes file."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    assert files, "not a git checkout"
    rounds = re.compile(r"_s\d+(/|$)")
    assert not [f for f in files if rounds.search(f)]
    notes, spec = "NOTES", "SPEC"   # spelled apart so that this file does not match itself
    pattern = re.compile(rf"{notes}\.md|{notes} §|[Ss]ession \d+|shared/{spec}|{spec} §|\bround \d+\b")
    offenders = []
    for f in files:
        path = ROOT / f
        if path.suffix not in {".py", ".md", ".toml", ".sh", ".xml", ".ipynb", ".txt", ""} or not path.is_file():
            continue
        for i, line in enumerate(path.read_text(errors="ignore").splitlines(), 1):
            if pattern.search(line) and f != "tests/test_repository.py":
                offenders.append(f"{f}:{i}: {line.strip()[:80]}")
    assert not offenders, "\n".join(offenders[:20])
