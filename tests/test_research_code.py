"""Research code lives in the top-level `research` package and imports like code: no script
under docs/, no sys.path edits, and every module's imports resolve (run them as
`python -m research.NAME`)."""

from __future__ import annotations

import ast
import importlib
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_no_research_scripts_under_docs():
    scripts = [p for p in (ROOT / "docs").rglob("*.py") if p.name != "site_hook.py"]
    assert not scripts, f"move these into research/: {scripts}"


def test_research_modules_import_like_code():
    for path in sorted((ROOT / "research").glob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        assert "sys.path" not in path.read_text(), f"{path.name} edits sys.path"
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                assert importlib.util.find_spec(name.split(".")[0]), f"{path.name}: {name}"
                if name.startswith("research."):
                    assert (ROOT / "research" / f"{name.split('.')[1]}.py").is_file(), name


LITERAL_CALLS = {"Path", "frozenset", "dict"}


def _literal(node: ast.expr) -> bool:
    """A value built from literals only: constants, containers of them, -x, Path/frozenset/dict
    of them."""
    if isinstance(node, ast.Constant):
        return True
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return all(_literal(e) for e in node.elts)
    if isinstance(node, ast.Dict):
        return all(k is not None and _literal(k) for k in node.keys) and all(
            _literal(v) for v in node.values
        )
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        return _literal(node.operand)
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
        return (
            node.func.id in LITERAL_CALLS
            and all(_literal(a) for a in node.args)
            and all(k.arg is not None and _literal(k.value) for k in node.keywords)
        )
    return False


def _main_guard(node: ast.stmt) -> bool:
    """`if __name__ == "__main__":` with no else."""
    if not isinstance(node, ast.If) or node.orelse:
        return False
    t = node.test
    return (
        isinstance(t, ast.Compare)
        and isinstance(t.left, ast.Name)
        and t.left.id == "__name__"
        and len(t.ops) == 1
        and isinstance(t.ops[0], ast.Eq)
        and isinstance(t.comparators[0], ast.Constant)
        and t.comparators[0].value == "__main__"
    )


def _inert(node: ast.stmt, first: bool) -> bool:
    if first and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
        return isinstance(node.value.value, str)  # the docstring
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        return True
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return True
    if isinstance(node, ast.Assign):
        return _literal(node.value)
    if isinstance(node, ast.AnnAssign):
        return node.value is None or _literal(node.value)
    return _main_guard(node)


def _research_modules() -> list[Path]:
    return sorted(p for p in (ROOT / "research").glob("*.py") if p.name != "__init__.py")


def test_research_modules_do_nothing_on_import(capsys):
    """Every research module keeps its work behind `if __name__ == "__main__":`: at top level
    only the docstring, imports, definitions and literal constants; importing one prints
    nothing (and so runs nothing of its script)."""
    bad = []
    for path in _research_modules():
        tree = ast.parse(path.read_text(), str(path))
        for i, node in enumerate(tree.body):
            if not _inert(node, first=i == 0):
                bad.append(f"{path.name}:{node.lineno}: {ast.unparse(node).splitlines()[0]}")
    assert not bad, "top-level work (move it into main()):\n" + "\n".join(bad)
    for path in _research_modules():
        importlib.import_module(f"research.{path.stem}")
        out, err = capsys.readouterr()
        assert (out, err) == ("", ""), f"importing research.{path.stem} printed {out + err!r}"
