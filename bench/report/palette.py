"""One colour and one marker per algorithm, the same in every figure (STYLE 13).

The registry's named algorithms (``bench list algos``; the ``all`` set) each have a fixed colour: Okabe and
Ito's colour-blind-safe eight (Okabe & Ito 2008, "Color Universal Design") for the paper's learners and
MDDPG(5), then five of Paul Tol's "muted" scheme (Tol 2021, "Colour schemes", SRON/EPS/TN/09-002) for the
others. Every algorithm also has its own marker, so two curves stay apart where colours alone would not
(grey-scale print, a reader's colour vision). Any other id (``td3-5-avg``, …) gets a fallback colour and marker
picked by a stable hash (CRC-32) of the id, so it too keeps them from figure to figure.
"""

from __future__ import annotations

import zlib

COLORS = {
    "ddpg": "#0072B2",           # Okabe-Ito blue
    "mmddpg-8-avg": "#D55E00",   # Okabe-Ito vermillion
    "td3": "#009E73",            # Okabe-Ito bluish green
    "sac": "#CC79A7",            # Okabe-Ito reddish purple
    "mddpg-5": "#E69F00",        # Okabe-Ito orange
    "mve": "#56B4E9",            # Okabe-Ito sky blue
    "steve": "#000000",          # Okabe-Ito black
    "mddpg-3": "#999933",        # Tol muted olive
    "mmddpg-8-min": "#882255",   # Tol muted wine
    "mmddpg-8-avg1": "#AA4499",  # Tol muted purple
    "redq": "#332288",           # Tol muted indigo
    "tqc": "#CC6677",            # Tol muted rose
}
"""Fixed colours of the registry's named algorithms (every id of the ``all`` set)."""

MARKERS = {"ddpg": "o", "mmddpg-8-avg": "s", "td3": "^", "sac": "D", "mddpg-5": "v", "mve": "P", "steve": "X",
           "mddpg-3": "<", "mmddpg-8-min": ">", "mmddpg-8-avg1": "p", "redq": "h", "tqc": "*"}
"""Fixed markers of the same algorithms."""

FALLBACK = ["#DDCC77", "#88CCEE", "#44AA99", "#117733", "#777777"]
"""Colours for any other id (Tol muted sand, cyan, teal, green; a grey), picked by CRC-32 of the id."""
FALLBACK_MARKERS = ["d", "H", "8", "1", "2"]


def _pick(key: str, choices: list[str]) -> str:
    return choices[zlib.crc32(key.encode()) % len(choices)]


def color(algo: str) -> str:
    """The colour of ``algo`` (case-insensitive) in every figure: :data:`COLORS`, else a hash-picked fallback."""
    key = algo.lower()
    return COLORS.get(key) or _pick(key, FALLBACK)


def marker(algo: str) -> str:
    """The marker of ``algo`` in every figure: :data:`MARKERS`, else a hash-picked fallback."""
    key = algo.lower()
    return MARKERS.get(key) or _pick(key, FALLBACK_MARKERS)


def colors(algos) -> dict[str, str]:
    """``{algo: color(algo)}`` for ``algos``, sorted."""
    return {a: color(a) for a in sorted(algos)}
