"""Research code lives in the top-level `research` package and imports like code: no script
under docs/, no sys.path edits, and every module's imports resolve (run them as
`python -m research.NAME`)."""

from __future__ import annotations

import ast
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
