"""The layering of the packages, read from the source (every import statement, those inside
functions included, relative ones resolved): factory/, buffer/ and learner/ import none of each
other nor nsf/, only common/ (which imports nothing of ours); only the CLI (nsf/cli.py, nsf/__main__.py, nsf/commands/) imports the CLI, in the
packages and in benchmarks/; no two modules import each other, directly or through others; configs/ is data (YAML) and
imports nothing; the stages are subpackages and the tests mirror the packages."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "configs", "factory", "buffer", "learner", "nsf")
LIBRARIES = ("factory", "buffer", "learner")
CLI_MODULES = ("nsf.cli", "nsf.__main__")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules(folders: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    """Every module of the folders: dotted name -> file."""
    return {_module_name(p): p for folder in folders for p in sorted((ROOT / folder).rglob("*.py"))}


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The module of ours a dotted import target lands in (the longest known prefix), or None."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        candidate = ".".join(parts[:k])
        if candidate in known:
            return candidate
    return None


def _imports(module: str, path: Path, known: dict[str, Path]) -> list[tuple[str, int]]:
    """(imported module of ours, line) for every import statement of the file."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # `from pkg import sub` imports the submodule pkg.sub when there is one.
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None)) in ("import_module", "__import__")):
            targets = [node.args[0].value]         # importlib.import_module("pkg.mod")
        for target in targets:
            resolved = _resolve(target, known)
            if resolved is not None and resolved != module:
                out.append((resolved, node.lineno))
    return out


def _graph(folders: tuple[str, ...] = PACKAGES) -> tuple[dict[str, Path], dict[str, list[tuple[str, int]]]]:
    known = _modules(folders)
    return known, {m: _imports(m, p, known) for m, p in known.items()}


def _where(known, module, line) -> str:
    return f"{known[module].relative_to(ROOT)}:{line}"


def test_the_walker_sees_relative_function_level_and_importlib_imports(tmp_path):
    path = tmp_path / "pkg" / "sub" / "mod.py"
    path.parent.mkdir(parents=True)
    path.write_text("import importlib\n"
                    "from . import sibling\n"
                    "from ..other import thing\n"
                    "def f():\n"
                    "    from factory.scene import Scene\n"
                    "    return importlib.import_module('nsf.commands.scene_add')\n")
    known = dict.fromkeys(["pkg.sub.mod", "pkg.sub.sibling", "pkg.other", "factory.scene",
                           "nsf.commands.scene_add"], path)
    assert sorted(_imports("pkg.sub.mod", path, known), key=lambda edge: edge[1]) == [
        ("pkg.sub.sibling", 2), ("pkg.other", 3), ("factory.scene", 5), ("nsf.commands.scene_add", 6)]
    known, graph = _graph()
    assert len(known) > 50 and "factory.scenes.scene_import" in known
    assert "factory.scenes.scene_import" in {target for target, _ in graph["nsf.commands.scene_add"]}


STAGES = ("factory.scenes", "factory.nerf", "factory.triplets", "nsf.job.cluster")


def test_the_stages_are_subpackages_and_the_tests_mirror_the_packages():
    known, _ = _graph()
    assert all(stage in known and known[stage].name == "__init__.py" for stage in STAGES)
    libraries = sorted(p.name for p in (ROOT / "tests").iterdir() if p.is_dir() and not p.name.startswith((".", "_")))
    assert libraries == sorted(set(PACKAGES) - {"configs"})
    for folder in libraries:      # each holds tests, named test_*.py as pytest collects them
        assert sorted((ROOT / "tests" / folder).glob("test_*.py")), folder


def test_configs_is_data_that_imports_nothing():
    known, graph = _graph()
    package = ROOT / "configs"
    assert [p.name for p in package.glob("*.py")] == ["__init__.py"]
    assert not graph["configs"]
    body = ast.parse((package / "__init__.py").read_text()).body
    assert len(body) == 1 and isinstance(body[0], ast.Expr)        # its docstring only


def test_libraries_import_none_of_each_other_nor_nsf():
    known, graph = _graph()
    bad = [f"{_where(known, module, line)}: {module} imports {target}"
           for module, edges in graph.items() if module.split(".")[0] in LIBRARIES
           for target, line in edges if target.split(".")[0] not in (module.split(".")[0], "common")]
    assert not bad, "\n".join(bad)


def test_common_imports_nothing_of_ours_but_itself():
    known, graph = _graph()
    bad = [f"{_where(known, module, line)}: {module} imports {target}"
           for module, edges in graph.items() if module.split(".")[0] == "common"
           for target, line in edges if target.split(".")[0] != "common"]
    assert not bad, "\n".join(bad)


def test_only_the_cli_imports_the_cli():
    known, graph = _graph(PACKAGES + ("benchmarks",))      # benchmarks call library functions

    def is_cli(module: str) -> bool:
        return module in CLI_MODULES or module == "nsf.commands" or module.startswith("nsf.commands.")

    bad = [f"{_where(known, module, line)}: {module} imports {target}"
           for module, edges in graph.items() if not is_cli(module)
           for target, line in edges if is_cli(target)]
    assert not bad, "\n".join(bad)


def _find_cycle(graph: dict[str, list[tuple[str, int]]]) -> list[str] | None:
    """One import cycle [a, b, ..., a] (depth-first search), or None."""
    state: dict[str, int] = {}                     # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for target, _ in graph[node]:
            if state.get(target) == 1:
                return path[path.index(target):] + [target]
            if target not in state:
                found = visit(target)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_find_cycle_reports_a_cycle():
    graph = {"a": [("b", 1)], "b": [("c", 1)], "c": [("a", 1)], "d": [("a", 1)]}
    assert _find_cycle(graph) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": [("b", 1)], "b": []}) is None


def test_no_import_cycles():
    known, graph = _graph()
    cycle = _find_cycle(graph)
    if cycle:
        lines = {(a, b): line for a in graph for b, line in graph[a]}
        steps = [f"{a} -> {b} ({_where(known, a, lines[a, b])})" for a, b in zip(cycle, cycle[1:])]
        raise AssertionError("import cycle: " + "; ".join(steps))
