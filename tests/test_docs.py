"""The documents: every relative link and image resolves inside the repository (issue 26)."""

from __future__ import annotations

import re

from tests.conftest import ROOT

DOCS = [ROOT / "README.md", ROOT / "CHANGES.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "compute" / "README.md",
        ROOT / "deploy" / "README.md"]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def links(text: str) -> list[str]:
    """Relative targets of markdown links and images (no URLs, no bare anchors), outside code blocks."""
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    return [t for t in LINK.findall(text) if not re.match(r"^(https?:|mailto:|#)", t)]


def test_every_relative_link_and_image_resolves() -> None:
    missing = []
    for doc in DOCS:
        for target in links(doc.read_text()):
            path = (doc.parent / target.split("#", 1)[0]).resolve()
            if not path.exists() or not path.is_relative_to(ROOT):
                missing.append(f"{doc.relative_to(ROOT)}: {target}")
    assert missing == []


def test_the_link_finder_sees_links_and_images() -> None:
    text = "see [ops](docs/operations.md#soak) and ![x](docs/images/a.webp \"t\"), not `[c](d)` nor [u](https://x)"
    assert links(text) == ["docs/operations.md#soak", "docs/images/a.webp"]
