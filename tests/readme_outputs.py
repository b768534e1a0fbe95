"""Rewrite the ```text block after each of README.md's ```python blocks with what that block
prints today (the same session as tests/test_readme.py::test_python_examples: a real
`d2r serve` on the embedded default model). Run after the default model changes, then read
the diff: `python tests/readme_outputs.py` from the repository root, in the [dev,sim] install."""

from __future__ import annotations

import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import readme_blocks as rb
from readme_walk import base_env, python_session
from test_readme import shell_commands


def main() -> None:
    text = rb.README.read_text()
    bs = rb.blocks(text)
    env = base_env()
    export = next(c for c in shell_commands() if c.text.startswith("export MUJOCO_GL="))
    env.update(rb.env_assignments(export.text.removeprefix("export ")))
    with tempfile.TemporaryDirectory() as logs:
        new = {i + 1: got for i, _, got in python_session(bs, rb.ROOT, env, Path(logs))}
    fences = list(re.finditer(r"^```(\w*)\n(.*?)^```$", text, re.M | re.S))
    assert len(fences) == len(bs)
    out, at = [], 0
    for k, m in enumerate(fences):
        if k in new:
            assert m.group(1) == "text", f"README line {bs[k].line}: not a ```text block"
            out += [text[at : m.start(2)], new[k]]
            at = m.end(2)
    rb.README.write_text("".join(out) + text[at:])
    print(f"rewrote {len(new)} output blocks of {rb.README}")


if __name__ == "__main__":
    main()
