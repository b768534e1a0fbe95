"""Rewrite the ```text block after each of the user guide's ```python blocks (README.md and
the pages of readme_blocks.PAGES) with what that block
prints today (the same session as tests/test_readme.py::test_python_examples: a real
`d2r serve` on the embedded default model). Run after the default model changes, then read
the diff: `python tests/readme_outputs.py` from the repository root, in the [dev,sim] install."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import readme_blocks as rb
from readme_walk import python_session


def splice(text: str, bs: list[rb.Block], printed) -> str:
    """`text` with the ```text block after each printed ```python block `i` replaced by `got`
    (`printed`: (i, block, got) in README order, as `python_session` returns them)."""
    out, at = [], 0
    for i, _, got in printed:  # the blocks come in order, so the spans do too
        after = bs[i + 1]
        assert after.lang == "text", f"{after.where}: not a ```text block"
        out += [text[at : after.span[0]], got]
        at = after.span[1]
    return "".join(out) + text[at:]


def main() -> None:
    with tempfile.TemporaryDirectory() as logs:
        printed = python_session(rb.blocks(), rb.ROOT, Path(logs))
    for page in rb.PAGES:
        text = page.read_text()
        bs = rb.blocks(text, page)
        # this page's printed blocks, by their index within the page
        mine = [(bs.index(b), b, got) for _, b, got in printed if b.page == rb.page_name(page)]
        page.write_text(splice(text, bs, mine))
        print(f"rewrote {len(mine)} output blocks of {rb.page_name(page)}")


if __name__ == "__main__":
    main()
