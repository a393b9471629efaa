"""One colour per agent and the other display conventions, shared by the MJCF team, recordings and figures.

The leader's colour is a neutral silver that no agent has (the agents' colours
are saturated hues), readable on a dark and on a light background; the team
aggregates (rms, max, percentiles) and the plot markers have colours of their
own too, so no line can be taken for another.
"""

from __future__ import annotations

import colorsys

import numpy as np

__all__ = ["agent_colors", "LEADER_COLOR", "PLOTTED_AGENTS", "TEAM_RMS_COLOR", "TEAM_MAX_COLOR", "PERCENTILE_COLORS",
           "BAND_COLOR", "WINDOW_COLOR", "AXIS_COLORS", "SWITCH_COLOR", "WIND_COLOR", "LIMIT_COLOR", "FLOOR_COLOR"]

# Recordings and figures draw per-agent lines for the first agents only.
PLOTTED_AGENTS = 10

# Tableau 10 with its grey replaced by yellow (grey is the leader's family):
# distinct for small teams, and what users know from matplotlib.
_AGENTS = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
        [140, 86, 75], [227, 119, 194], [245, 215, 0], [188, 189, 34], [23, 190, 207],
    ],
    dtype=np.uint8,
)
LEADER_COLOR = np.array([190, 190, 190], dtype=np.uint8)  # silver: the virtual leader x0 (no agent is grey)
# Dim grey: readable on the viewer's dark and light themes (white vanished on the light one), and no agent's hue.
TEAM_RMS_COLOR = np.array([120, 120, 120], dtype=np.uint8)
TEAM_MAX_COLOR = np.array([255, 110, 255], dtype=np.uint8)  # light magenta
PERCENTILE_COLORS = np.array([[100, 200, 255], [255, 200, 60], [255, 90, 90]], dtype=np.uint8)  # p50, p95, max
BAND_COLOR = np.array([110, 220, 110], dtype=np.uint8)  # the settling band
WINDOW_COLOR = np.array([0, 150, 160], dtype=np.uint8)  # the evaluation window's start (dark teal: not the band's green)
# Per-axis team lines where no agent is drawn (x, y, z): none is the floor's orange or a marker's colour.
AXIS_COLORS = np.array([[60, 140, 230], [215, 50, 140], [130, 130, 20]], dtype=np.uint8)
SWITCH_COLOR = np.array([150, 130, 230], dtype=np.uint8)  # topology switches
WIND_COLOR = np.array([90, 200, 255], dtype=np.uint8)
LIMIT_COLOR = np.array([255, 70, 70], dtype=np.uint8)  # an actuator's limit
FLOOR_COLOR = np.array([255, 170, 60], dtype=np.uint8)  # a modelled error floor


def agent_colors(n: int) -> np.ndarray:
    """RGB colours, shape (n, 3), uint8; the palette above up to ten agents, then golden-ratio hues (never grey)."""
    if n <= len(_AGENTS):
        return _AGENTS[:n].copy()
    hues = (np.arange(n) * 0.61803398875) % 1.0
    return np.array([[round(255 * c) for c in colorsys.hsv_to_rgb(h, 0.65, 0.9)] for h in hues], dtype=np.uint8)
