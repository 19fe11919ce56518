"""Layout checks of a page in Chromium (Playwright): the boxes of its visible text and controls,
and which of them overlap. Used by the feedback page's browser tests."""

from __future__ import annotations

from typing import Any

TEXT_BOXES = """() => {
  const boxes = [];
  const add = (what, r) => {
    if (r.width > 0.5 && r.height > 0.5) boxes.push({
      what, left: r.left + scrollX, top: r.top + scrollY, right: r.right + scrollX,
      bottom: r.bottom + scrollY,
    });
  };
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  for (let node = walker.nextNode(); node; node = walker.nextNode()) {
    const text = node.textContent.trim();
    const parent = node.parentElement;
    if (!text || !parent || parent.closest("script, style, select, button")) continue;
    if (!parent.checkVisibility({ opacityProperty: true, visibilityProperty: true })) continue;
    const range = document.createRange();
    range.selectNodeContents(node);
    for (const r of range.getClientRects()) add(text.slice(0, 50), r);
  }
  for (const el of document.querySelectorAll("select, input, button, textarea")) {
    if (el.type === "hidden" || !el.checkVisibility({ visibilityProperty: true })) continue;
    add(`<${el.tagName.toLowerCase()}> ${(el.innerText || el.dataset.tlx || el.dataset.skip
      || el.dataset.rank || "").trim().slice(0, 40)}`, el.getBoundingClientRect());
  }
  const canvas = document.getElementById("view");
  if (canvas && canvas.checkVisibility() && typeof pathBox === "function" && pathBox()) {
    const p = pathBox();
    add("<the path on the canvas>", new DOMRect(p.left, p.top, p.right - p.left, p.bottom - p.top));
  }
  return boxes;
}"""
"""JS: every visible text line box (a text node's client rects, one per line), every visible
form control and button, and the path's box on the canvas (feedback.js `pathBox`), in document
px: [{what, left, top, right, bottom}]."""


def text_boxes(page: Any) -> list[dict[str, Any]]:
    """TEXT_BOXES of `page`."""
    boxes: list[dict[str, Any]] = page.evaluate(TEXT_BOXES)
    return boxes


def overlaps(boxes: list[dict[str, Any]], slack: float = 1.0) -> list[tuple[str, str]]:
    """Pairs of `boxes` that intersect by more than `slack` px both ways (touching boxes, as
    words side by side, do not)."""
    found = []
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            width = min(a["right"], b["right"]) - max(a["left"], b["left"])
            height = min(a["bottom"], b["bottom"]) - max(a["top"], b["top"])
            if width > slack and height > slack:
                found.append((a["what"], b["what"]))
    return found


def fits_the_width(page: Any) -> bool:
    """Whether nothing of `page` sticks out to the right (no horizontal scrolling)."""
    return bool(page.evaluate("document.documentElement.scrollWidth <= innerWidth + 1"))
