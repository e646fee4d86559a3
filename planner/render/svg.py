"""SVG primitives of the plan pictures: a thin ElementTree builder and stable number and text formatting.

Everything that turns a number or a text into the document's characters is here, so that the output is
deterministic (fixed float formatting, no locale) and a golden file can pin it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

SVG_NS = "http://www.w3.org/2000/svg"
FONT = "DejaVu Sans, Verdana, Arial, Helvetica, sans-serif"
CHAR_WIDTH = 0.62
"""Average advance of a character as a fraction of the font size (a safe over-estimate for sans fonts)."""
MAX_TEXT_CHARS = 110


def num(value: float) -> str:
    """Stable float text: two decimals at most, no trailing zeros, never ``-0``."""
    text = f"{value:.2f}".rstrip("0").rstrip(".")
    return "0" if text in {"-0", ""} else text


def pt(x: float, y: float) -> str:
    return f"{num(x)},{num(y)}"


def clip(text: str, limit: int = MAX_TEXT_CHARS) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def text_width(text: str, size: float) -> float:
    return len(text) * size * CHAR_WIDTH


def ranges(times: Sequence[int]) -> str:
    """Sorted time steps as compact text: ``[0, 1, 4, 5, 6]`` -> ``"0-1,4-6"`` (the paper's Figure 4)."""
    parts: list[str] = []
    start = prev = times[0]
    for t in times[1:]:
        if t == prev + 1:
            prev = t
            continue
        parts.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = t
    parts.append(str(start) if start == prev else f"{start}-{prev}")
    return ",".join(parts)


class Svg:
    """A thin builder over ElementTree that formats numbers once and keeps ids unique per document."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix

    def id(self, name: str) -> str:
        return f"{self.prefix}-{name}"

    @staticmethod
    def el(
        parent: ET.Element, tag: str, attrs: Mapping[str, str | float] | None = None, text: str = ""
    ) -> ET.Element:
        node = ET.SubElement(parent, tag)
        for key, value in (attrs or {}).items():
            node.set(key, value if isinstance(value, str) else num(value))
        if text:
            node.text = text
        return node
