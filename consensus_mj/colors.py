"""One colour per agent and other display conventions, shared by the MJCF team, recordings and figures."""

from __future__ import annotations

import colorsys

import numpy as np

__all__ = ["agent_colors", "LEADER_COLOR", "PLOTTED_AGENTS"]

# Recordings and figures draw per-agent lines for the first agents only.
PLOTTED_AGENTS = 10

# Tableau 10: distinct for small teams, and what users know from matplotlib.
_TAB10 = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
        [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
    ],
    dtype=np.uint8,
)
LEADER_COLOR = np.array([255, 215, 0], dtype=np.uint8)  # gold: the virtual leader


def agent_colors(n: int) -> np.ndarray:
    """RGB colours, shape (n, 3), uint8; Tableau 10 up to ten agents, then golden-ratio hues."""
    if n <= len(_TAB10):
        return _TAB10[:n].copy()
    hues = (np.arange(n) * 0.61803398875) % 1.0
    return np.array([[round(255 * c) for c in colorsys.hsv_to_rgb(h, 0.65, 0.9)] for h in hues], dtype=np.uint8)
