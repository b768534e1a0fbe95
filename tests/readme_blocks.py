"""The user guide's fenced blocks and the commands in them, for tests/test_readme.py.

The guide is README.md and the pages it links for the details (`PAGES`), read in that order
as one document: a page's commands may use what an earlier page's made, and its Python blocks
continue the README's session. Each block and command knows its page and line (`where`).

A ```bash block is a list of commands (a trailing backslash continues a line, `#` starts a
comment outside quotes); a ```text block with `$ CMD` lines is a transcript: each command with
the output printed under it. `d2r_argv` finds the `d2r` argument list in a command, however it
is spelled (`d2r`, `.venv/bin/d2r`, `python -m dream2reward.cli.main`, `torchrun ... -m
dream2reward.cli.main`, after `VAR=value` assignments)."""

from __future__ import annotations

import itertools
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# README first, then the guide pages in the order the walkthrough runs them
PAGES = (
    README,
    ROOT / "docs/guide/rl.md",
    ROOT / "docs/guide/labelling.md",
    ROOT / "docs/guide/operations.md",
    ROOT / "docs/research/history.md",
)


def page_name(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


@dataclass(frozen=True)
class Block:
    lang: str
    text: str
    line: int  # of the opening fence, 1-based
    span: tuple[int, int] = (0, 0)  # the body's [start, end) offsets in its page's text
    page: str = "README.md"

    @property
    def where(self) -> str:
        return f"{self.page} line {self.line}"


@dataclass(frozen=True)
class Command:
    text: str  # one command: continuation lines joined, comment dropped
    line: int
    output: str | None = None  # transcripts: the lines printed under `$ CMD`
    page: str = "README.md"

    @property
    def where(self) -> str:
        return f"{self.page} line {self.line}"


def blocks(text: str | None = None, page: Path = README) -> list[Block]:
    """The blocks of `text` (of `page`), or with no text those of every page, in order."""
    if text is None:
        return [b for p in PAGES for b in blocks(p.read_text(), p)]
    out = []
    for m in re.finditer(r"^```(\w*)\n(.*?)^```$", text, re.M | re.S):
        line = text.count("\n", 0, m.start()) + 1
        out.append(Block(m.group(1), m.group(2), line, m.span(2), page_name(page)))
    return out


def commands(bs: list[Block] | None = None) -> list[Command]:
    """Every shell command of the README in order: ```bash blocks and `$ ` transcript lines."""
    out = []
    for b in blocks() if bs is None else bs:
        out += shell_commands(b) if b.lang == "bash" else []
        out += transcript_commands(b) if b.lang == "text" else []
    return out


def strip_comment(line: str) -> str:
    """`line` without a shell comment: `#` at the start or after a blank, outside quotes."""
    quote = None
    for i, c in enumerate(line):
        if quote:
            if c == quote:
                quote = None
            elif c == "\\" and quote == '"':
                continue
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i].rstrip()
    return line.rstrip()


def shell_commands(block: Block) -> list[Command]:
    cmds, pending, start = [], "", 0
    for i, raw in enumerate(block.text.splitlines()):
        line = strip_comment(raw)
        if not pending:
            start = block.line + 1 + i
        if line.endswith("\\"):
            pending += line[:-1].strip() + " "
            continue
        text = (pending + line.strip()).strip()
        pending = ""
        if text:
            cmds.append(Command(text, start, page=block.page))
    assert not pending, f"{block.page} line {start}: a continuation with nothing after it"
    return cmds


def transcript_commands(block: Block) -> list[Command]:
    cmds: list[Command] = []
    lines = block.text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("$ "):
            out = []
            for later in lines[i + 1 :]:
                if later.startswith("$ "):
                    break
                out.append(later)
            text = strip_comment(line[2:]).strip()
            cmds.append(Command(text, block.line + 1 + i, "\n".join(out), block.page))
    return cmds


def segments(command: str) -> list[str]:
    """The simple commands of a command line: split at &&, ||, ;, | outside quotes."""
    parts, cur, quote, i = [], "", None, 0
    while i < len(command):
        c = command[i]
        if quote:
            quote = None if c == quote else quote
        elif c in "'\"":
            quote = c
        elif command.startswith(("&&", "||"), i) or c in ";|":
            parts.append(cur.strip())
            cur, i = "", i + (2 if command[i : i + 2] in ("&&", "||") else 1)
            continue
        cur += c
        i += 1
    parts.append(cur.strip())
    return [p for p in parts if p]


def words(segment: str) -> list[str]:
    """A simple command's words, without leading VAR=value assignments."""
    w = shlex.split(segment)
    while w and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", w[0]):
        w = w[1:]
    return w


def d2r_argv(segment: str) -> list[str] | None:
    """The argument list `d2r` gets from this simple command, or None if it is no `d2r`."""
    w = words(segment)
    if not w:
        return None
    if w[0] == "d2r" or w[0].endswith("/d2r"):
        return w[1:]
    if w[0] == "torchrun" or re.fullmatch(r"(.*/)?python3?", w[0]):
        for i in range(len(w) - 1):
            if w[i] == "-m" and w[i + 1] == "dream2reward.cli.main":
                return w[i + 2 :]
    return None


def env_assignments(segment: str) -> dict[str, str]:
    """The VAR=value words before a simple command."""
    out = {}
    for w in shlex.split(segment):
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)=(.*)", w)
        if not m:
            break
        out[m.group(1)] = m.group(2)
    return out


_NUMBER = re.compile(r"[+-]?(?:\d+\.\d*|\.\d+|\d+)(?:e[+-]?\d+)?")


def tokens(line: str) -> list[str | float | int]:
    """A line as text pieces (blanks collapsed) and numbers (ints and floats), in order."""
    out: list[str | float | int] = []
    pos = 0
    for m in _NUMBER.finditer(line):
        text = " ".join(line[pos : m.start()].split())
        if text:
            out.append(text)
        s = m.group()
        out.append(float(s) if any(c in s for c in ".e") else int(s))
        pos = m.end()
    if " ".join(line[pos:].split()):
        out.append(" ".join(line[pos:].split()))
    return out


def same_text(got: str, want: str, tol: float = 2e-4, floats: bool = True) -> str | None:
    """None if `got` reads as `want` line by line: the same text and integers, floats within
    `tol` (or, with floats=False, anywhere: runs that are not deterministic); else why not."""
    g, w = got.strip().splitlines(), want.strip().splitlines()
    if len(g) != len(w):
        return f"{len(g)} lines, the README shows {len(w)}:\n{got}"
    for a, b in zip(g, w, strict=True):
        ta, tb = tokens(a), tokens(b)
        if len(ta) != len(tb):
            return f"{a!r} does not read as {b!r}"
        for x, y in zip(ta, tb, strict=True):
            if isinstance(y, float) and isinstance(x, float | int):
                if floats and abs(x - y) > tol:
                    return f"{a!r} != {b!r}"
            elif x != y:
                return f"{a!r} != {b!r}"
    return None


def check_metrics(got: str, want: list[str]) -> str | None:
    """None if Prometheus lines `got` have the names and labels of `want`, in order, and the
    same values but for process_* (this process) and server_id (host name:port)."""

    def parse(lines):
        out = []
        for line in lines:
            name, labels, value = re.fullmatch(r"(\w+)(\{.*\})? (\S+)", line).groups()
            labels = re.sub(r'server_id="[^"]*"', "server_id", labels or "")
            out.append((name, labels, None if name.startswith("process_") else float(value)))
        return out

    g, w = parse(got.strip().splitlines()), parse(want)
    return None if g == w else f"metrics differ:\n{got}"


def check_pip(segment: str) -> None:
    """`pip install -c FILE -e PATH[extras] ...`: the files, paths and extras exist."""
    import tomllib

    w = words(segment)
    for flag, value in itertools.pairwise(w):
        if flag == "-c":
            assert (ROOT / value).is_file(), segment
        if flag == "-e":
            path, _, extras = value.partition("[")
            meta = tomllib.loads((ROOT / path / "pyproject.toml").read_text())["project"]
            for extra in filter(None, extras.rstrip("]").split(",")):
                assert extra in meta.get("optional-dependencies", {}), (segment, extra)
