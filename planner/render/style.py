"""How agents and labels look: colours, dashes, hatch patterns, and the name heuristics behind them.

An agent is drawn as an oval if it is "obviously" aerial and as a rectangle otherwise (the paper's Figure
4); a label gets a fill that follows map conventions when its name suggests one (water blue, goal green).
Both are guesses from names only and never change what the plan means.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

# Label fills: (base, ink, pattern). Each entry differs from the others in its pattern and in the lightness
# of its base, so labels stay apart in greyscale; hues follow common map conventions when a label's name
# suggests one (water blue, goal green), see LABEL_HINTS.
LABEL_STYLES: tuple[tuple[str, str, str], ...] = (
    ("#b9d6f2", "#1f5f9e", "diag"),
    ("#d3ecc8", "#2e7d32", "dots"),
    ("#f7e7a1", "#8a6d00", "cross"),
    ("#dccbf0", "#6a3d9a", "horiz"),
    ("#f6c7a3", "#b4541a", "vert"),
    ("#c9c9c9", "#4a4a4a", "grid"),
    ("#f3c6dc", "#a8326e", "anti"),
    ("#e9f6f4", "#2a8076", "checker"),
)
LABEL_HINTS: tuple[tuple[tuple[str, ...], int], ...] = (
    (("water", "river", "lake", "sea", "pond", "flood"), 0),
    (("goal", "target", "village", "destination"), 1),
    (("scenic", "photo", "view", "picture"), 2),
    (("upload", "wifi", "station", "base", "depot"), 3),
    (("supply", "supplies", "charge", "fuel"), 4),
    (("obstacle", "wall", "rock", "bridge"), 5),
)

# Agent colours: dark enough for white text on a filled marker (contrast >= 4.5:1), neighbours at different
# greyscale levels; the dash pattern (also on the marker outlines) cycles with a different period, so colour
# and dash together tell 40 agents apart even in greyscale.
AGENT_COLOURS: tuple[str, ...] = (
    "#0b5394",
    "#c0461b",
    "#123d22",
    "#7b2d8e",
    "#9c5a00",
    "#222222",
    "#a3245f",
    "#1c6f78",
)
AGENT_DASHES: tuple[str, ...] = ("", "8 4", "2 3", "10 3 2 3", "5 5")

# Capabilities and ids that make an agent "obviously" aerial (drawn as an oval, like the paper's Figure 4)
# or ground (a rectangle). Anything else falls back to its id, and then to a rectangle.
AERIAL_WORDS = (
    "aerial",
    "air",
    "drone",
    "uav",
    "fly",
    "flie",
    "flight",
    "quad",
    "copter",
    "heli",
    "hover",
    "carry",
    "inspect",
)
GROUND_WORDS = ("ground", "rover", "ugv", "wheel", "track", "legged", "truck", "tank", "crawler")


@dataclass(frozen=True)
class AgentStyle:
    index: int
    id: str
    colour: str
    dash: str
    aerial: bool
    capabilities: tuple[str, ...]


def words_hit(words: Iterable[str], vocabulary: Sequence[str]) -> bool:
    """Whether a word of ``words`` (split at non-letters, so "aerial1" gives "aerial") starts with a
    vocabulary entry."""
    tokens = [token for word in words for token in re.split(r"[^a-z]+", word.lower()) if token]
    return any(token.startswith(v) for token in tokens for v in vocabulary)


def is_aerial(agent_id: str, capabilities: Sequence[str]) -> bool:
    """Aerial (oval) or ground (rectangle), by the capabilities' roles where obvious, else by the id."""
    if words_hit(capabilities, AERIAL_WORDS) and not words_hit(capabilities, GROUND_WORDS):
        return True
    if words_hit(capabilities, GROUND_WORDS) and not words_hit(capabilities, AERIAL_WORDS):
        return False
    return words_hit([agent_id], AERIAL_WORDS) and not words_hit([agent_id], GROUND_WORDS)


def label_styles(labels: Sequence[str]) -> dict[str, tuple[str, str, str]]:
    """A style per label: hinted labels take their conventional entry first, the rest fill in by order."""
    chosen: dict[str, int] = {}
    used: set[int] = set()
    for label in labels:
        for words, slot in LABEL_HINTS:
            if slot not in used and words_hit([label], words):
                chosen[label] = slot
                used.add(slot)
                break
    # Unhinted labels take the entries no convention names first, and water's blue last: a "Dock" drawn as
    # water would say something its name does not.
    hinted = [slot for _, slot in LABEL_HINTS]
    order = [i for i in range(len(LABEL_STYLES)) if i not in hinted] + hinted[::-1]
    free = [i for i in order if i not in used]
    overflow = len(LABEL_STYLES)
    for label in labels:
        if label in chosen:
            continue
        if free:
            chosen[label] = free.pop(0)
        else:
            chosen[label] = overflow
            overflow += 1
    styles = {}
    n = len(LABEL_STYLES)
    for label, slot in chosen.items():
        base, ink, _ = LABEL_STYLES[slot % n]
        # Beyond eight labels, shift the pattern against the colour so the pair stays unique.
        pattern = LABEL_STYLES[(slot + slot // n) % n][2]
        styles[label] = (base, ink, pattern)
    return styles
