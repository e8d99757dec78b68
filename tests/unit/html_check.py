"""Check a written HTML report with Python's ``html.parser``: every element closed in order
(void elements aside), and every ``href`` / ``src`` either an embedded ``data:`` URI or a
relative link to a file that exists beside the page. Shared by the unit and e2e tests."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source",
        "track", "wbr"}  # fmt: skip


class _Checker(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.links: list[str] = []
        self.tags: dict[str, int] = {}

    def _attrs(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags[tag] = self.tags.get(tag, 0) + 1
        for k, v in attrs:
            if k in ("href", "src"):
                self.links.append(v or "")
        if tag == "script":
            self.errors.append(f"line {self.getpos()[0]}: a script (the page has none)")

    def handle_starttag(self, tag, attrs):
        self._attrs(tag, attrs)
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self._attrs(tag, attrs)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            top = self.stack[-1] if self.stack else None
            self.errors.append(f"line {self.getpos()[0]}: </{tag}> closes <{top}>")
        else:
            self.stack.pop()


def check_html(path: Path) -> dict[str, int]:
    """Assert ``path`` is well nested and every link resolves; its tag counts."""
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    c = _Checker()
    c.feed(text)
    c.close()
    assert not c.errors, c.errors[:5]
    assert c.stack == [], f"unclosed: {c.stack}"
    for link in c.links:
        if link.startswith("data:"):
            continue
        parts = urlsplit(link)
        assert not parts.scheme and not parts.netloc, f"not relative: {link}"
        target = (path.parent / unquote(parts.path)).resolve()
        assert target.is_relative_to(path.parent.resolve()), f"outside the report: {link}"
        assert target.is_file(), f"no such file: {link}"
    return c.tags | {"links": len(c.links)}
