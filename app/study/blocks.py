"""The blocks of a report document and their renderers: a report is a sequence of typed blocks
(`Heading`, `Paragraph`, `Items`, `Table`, `Figure`), built once and written by one `Renderer`
per format (`Markdown`, `Html`); `fmt` formats a table's cells.

The study's report (`app.study.report`), its order-effects section (`app.study.order_effects`)
and the sweep's report (`app.study.sweep_report`) are made of these blocks.
"""

from __future__ import annotations

import html
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class Heading:
    """A section title; level 1 is the document's title."""

    text: str
    level: int = 2


@dataclass(frozen=True, slots=True)
class Paragraph:
    text: str
    warning: bool = False
    """A warning the reader must not miss: rendered marked and emphasised."""


@dataclass(frozen=True, slots=True)
class Items:
    """A bulleted list."""

    items: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Table:
    head: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    """Each row as many cells as `head`, already formatted."""


@dataclass(frozen=True, slots=True)
class Figure:
    """A PNG in the output folder, with the number of the paper's figure it reproduces."""

    number: int
    file: str
    caption: str

    @property
    def label(self) -> str:
        return f"Fig. {self.number}. {self.caption}"


Block = Heading | Paragraph | Items | Table | Figure


class Renderer(ABC):
    """One output format: how each kind of block is written; `render` walks the blocks."""

    prefix = ""
    """Written before the first block."""
    suffix = ""
    """Written after the last block."""

    def render(self, blocks: Sequence[Block]) -> str:
        parts = [self.prefix]
        for block in blocks:
            match block:
                case Heading():
                    parts.append(self.heading(block))
                case Paragraph():
                    parts.append(self.paragraph(block))
                case Items():
                    parts.append(self.items(block))
                case Table():
                    parts.append(self.table(block))
                case Figure():
                    parts.append(self.figure(block))
        parts.append(self.suffix)
        return "\n".join(part for part in parts if part)

    @abstractmethod
    def heading(self, block: Heading) -> str: ...
    @abstractmethod
    def paragraph(self, block: Paragraph) -> str: ...
    @abstractmethod
    def items(self, block: Items) -> str: ...
    @abstractmethod
    def table(self, block: Table) -> str: ...
    @abstractmethod
    def figure(self, block: Figure) -> str: ...


class Markdown(Renderer):
    """GitHub-flavoured Markdown; every block ends with a blank line."""

    def heading(self, block: Heading) -> str:
        return f"{'#' * block.level} {block.text}\n"

    def paragraph(self, block: Paragraph) -> str:
        return f"> **Warning:** {block.text}\n" if block.warning else f"{block.text}\n"

    def items(self, block: Items) -> str:
        return "".join(f"- {item}\n" for item in block.items)

    def table(self, block: Table) -> str:
        def row(cells: tuple[str, ...]) -> str:
            return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

        lines = [row(block.head), "|" + "---|" * len(block.head)]
        lines += [row(cells) for cells in block.rows]
        return "\n".join(lines) + "\n"

    def figure(self, block: Figure) -> str:
        return f"![{block.label}]({block.file})\n\n{block.label}\n"


def _tag(name: str, content: str, attributes: str = "") -> str:
    """<name attributes>content</name>; `content` is HTML already."""
    return f"<{name}{' ' + attributes if attributes else ''}>{content}</{name}>"


class Html(Renderer):
    """One standalone HTML page; every text is escaped."""

    prefix = (
        "<!doctype html><html><head><meta charset='utf-8'><title>Study report</title>\n"
        "<style>body{font-family:sans-serif;max-width:1300px;margin:auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px}"
        "img{max-width:100%}.notice{border-left:4px solid #c44e52;padding-left:8px}"
        "</style></head><body>"
    )
    suffix = "</body></html>"

    def heading(self, block: Heading) -> str:
        return _tag(f"h{block.level}", html.escape(block.text))

    def paragraph(self, block: Paragraph) -> str:
        if not block.warning:
            return _tag("p", html.escape(block.text))
        warning = _tag("strong", "Warning:")
        return _tag("p", f"{warning} {html.escape(block.text)}", "class='notice'")

    def items(self, block: Items) -> str:
        return _tag("ul", "".join(_tag("li", html.escape(item)) for item in block.items))

    def table(self, block: Table) -> str:
        head = _tag("tr", "".join(_tag("th", html.escape(c)) for c in block.head))
        rows = (_tag("tr", "".join(_tag("td", html.escape(c)) for c in r)) for r in block.rows)
        return _tag("table", head + "".join(rows))

    def figure(self, block: Figure) -> str:
        image = f"<img src='{html.escape(block.file)}'>"
        return _tag("figure", image + _tag("figcaption", html.escape(block.label)))


def fmt(value: Any, digits: int = 4) -> str:
    """A cell: '-' for None or a non-finite number, floats to `digits` significant digits."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)
