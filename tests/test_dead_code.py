"""No dead code: every function, method and class defined in factory/, buffer/, learner/ and nsf/
is referred to somewhere in the repository's Python (packages, tests, benchmarks) other than
its own definition: as a name, an attribute, an imported name or a string (getattr, Ray's
``actor.method.remote``)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("factory", "buffer", "learner", "nsf")
READERS = PACKAGES + ("tests", "benchmarks")


def _references(tree: ast.AST) -> set[str]:
    """Every identifier the code uses (not the names it defines)."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name):
            out.add(node.id)
        elif isinstance(node, ast.Attribute):
            out.add(node.attr)
        elif isinstance(node, ast.alias):
            out.add(node.name.rpartition(".")[2])
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.isidentifier():
            out.add(node.value)
    return out


def _definitions(tree: ast.AST) -> list[tuple[str, int]]:
    return [(node.name, node.lineno) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and not (node.name.startswith("__") and node.name.endswith("__"))]


def test_every_definition_has_a_user():
    trees = {p: ast.parse(p.read_text(), filename=str(p)) for d in READERS for p in sorted((ROOT / d).rglob("*.py"))}
    used: set[str] = set().union(*(_references(t) for t in trees.values()))
    unused = [f"{p.relative_to(ROOT)}:{line}: {name}" for p, t in trees.items() if p.relative_to(ROOT).parts[0] in PACKAGES
              for name, line in _definitions(t) if name not in used]
    assert not unused, "defined but never used:\n" + "\n".join(unused)


def test_an_unused_definition_is_found():
    tree = ast.parse("def used():\n    pass\n\ndef unused():\n    used()\n")
    assert [name for name, _ in _definitions(tree) if name not in _references(tree)] == ["unused"]
