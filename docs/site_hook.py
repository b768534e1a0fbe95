"""MkDocs hook (mkdocs.yml): the pages that live outside docs/ join the site.

README.md becomes the home page, MODEL_CARD.md and CHANGELOG.md pages of their own, and the
wire format a page generated from the .proto. Their links are rewritten from the repository's
layout to the site's; a link to anything the site does not hold (research reports, examples,
source files) points at the file in the repository as text, so the strict build checks every
link that stays a link.
"""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
# repository file -> site page
OUTSIDE = {
    "README.md": "index.md",
    "MODEL_CARD.md": "model-card.md",
    "CHANGELOG.md": "changelog.md",
}
IN_SITE = ("guide/", "reference/", "architecture.md", "scale-out.md")
PROTO = "proto/dream2reward/v1/reward.proto"


def site_link(target: str, page_dir: str) -> str | None:
    """The site path of a link in a page under `page_dir` (repository-relative), or None."""
    if re.match(r"^[a-z]+:|^#", target):
        return target
    path, _, anchor = target.partition("#")
    repo = (Path(page_dir) / path).as_posix()
    parts: list[str] = []
    for p in repo.split("/"):
        if p == "..":
            parts = parts[:-1]
        elif p not in ("", "."):
            parts.append(p)
    repo = "/".join(parts)
    if repo in OUTSIDE:
        site = OUTSIDE[repo]
    elif repo.startswith("docs/") and repo[5:].startswith(IN_SITE):
        site = repo[5:]
    else:
        return None
    return site + (f"#{anchor}" if anchor else "")


def rewrite(markdown: str, page_dir: str, site_dir: str) -> str:
    """Links of a page at `page_dir` in the repository, served from `site_dir` in the site."""

    def one(m: re.Match) -> str:
        bang, text, target = m.group(1), m.group(2), m.group(3)
        site = site_link(target, page_dir)
        if site is None:
            return f"{'figure: ' if bang else ''}{text} (`{target}` in the repository)"
        if re.match(r"^[a-z]+:|^#", site):
            return m.group(0)
        depth = len([p for p in site_dir.split("/") if p])
        return f"{bang}[{text}]({'../' * depth}{site})"

    return re.sub(r"(!?)\[([^\]]+)\]\(([^)\s]+)\)", one, markdown)


def on_files(files, config):
    for repo, site in OUTSIDE.items():
        text = rewrite((ROOT / repo).read_text(), "", "")
        files.append(File.generated(config, site, content=text))
    proto = (ROOT / PROTO).read_text()
    page = f"# Wire format\n\n`{PROTO}`, the contract between client and server.\n\n"
    files.append(
        File.generated(config, "reference/proto.md", content=page + f"```protobuf\n{proto}```\n")
    )
    return files


def on_page_markdown(markdown, page, config, files):
    src = page.file.src_uri
    if src in OUTSIDE.values() or src == "reference/proto.md":
        return markdown
    site_dir = str(Path(src).parent)
    return rewrite(markdown, "docs/" + site_dir, site_dir if site_dir != "." else "")
