"""Colours of the view, the MCAP scene and the stills: one per robot id, stable and distinct.

The first robots take a qualitative palette (Tableau 10 without its purple and grey, which mean
humans and obstacles here); later ids walk the hue circle by the golden angle, skipping the
humans' purple band, with two lightness levels, so that neighbouring ids never look alike.

>>> robot_color(0), robot_color(7)
('#1f77b4', '#17becf')
>>> len({robot_color(i) for i in range(200)})
200
"""

from __future__ import annotations

import colorsys
import math

BASE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#8c564b", "#e377c2", "#bcbd22", "#17becf")
HUMAN = "#6a3d9a"  # humans and their predictions
OBSTACLE = "#595959"
BOUNDARY = "#111111"
CONTACT = "#e00000"  # a contact (collision) marker
INTRUSION = "#ff8c00"  # a D_s intrusion ring
GOLDEN_ANGLE = 137.50776405  # [deg]
_PURPLE_BAND = (250.0, 300.0)  # [deg] hues left to the humans


def robot_color(robot_id: int) -> str:
    """'#rrggbb' of robot ``robot_id`` (any int >= 0), the same in every view of every run."""
    i = int(robot_id)
    if i < 0:
        raise ValueError(f"a robot id is >= 0, got {robot_id}")
    if i < len(BASE):
        return BASE[i]
    k = i - len(BASE)
    hue = (k * GOLDEN_ANGLE) % 360.0
    lo, hi = _PURPLE_BAND
    if lo <= hue < hi:  # out of the purple band, into magenta
        hue = (hue + 55.0) % 360.0
    light = 0.42 if (k // 3) % 2 == 0 else 0.56
    sat = 0.72 + 0.2 * math.sin(k)  # a little jitter so equal hues rarely repeat
    r, g, b = colorsys.hls_to_rgb(hue / 360.0, light, min(max(sat, 0.5), 0.95))
    return "#{:02x}{:02x}{:02x}".format(*(round(255 * c) for c in (r, g, b)))


def rgb(color: str) -> tuple[int, int, int]:
    """'#rrggbb' -> (r, g, b) in 0..255."""
    c = color.lstrip("#")
    return int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16)


def rgba01(color: str, alpha: float = 1.0) -> dict:
    """'#rrggbb' -> Foxglove's {r, g, b, a} in 0..1."""
    r, g, b = rgb(color)
    return {"r": r / 255.0, "g": g / 255.0, "b": b / 255.0, "a": float(alpha)}
