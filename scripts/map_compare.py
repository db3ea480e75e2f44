"""Geometry shared by scripts/lanelet2_check.py and scripts/opendrive_check.py: how far apart
two polylines lie (metres)."""

import math


def point_to_polyline(p, line):
    """The distance from point `p` to the polyline `line` (a list of (x, y))."""
    best = math.inf
    for a, b in zip(line, line[1:]):
        dx, dy = b[0] - a[0], b[1] - a[1]
        n = dx * dx + dy * dy
        t = 0.0 if n == 0 else max(0.0, min(1.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / n))
        best = min(best, math.hypot(p[0] - a[0] - t * dx, p[1] - a[1] - t * dy))
    return best


def apart(a, b):
    """The largest distance from a point of either polyline to the other."""
    return max(max(point_to_polyline(p, b) for p in a), max(point_to_polyline(p, a) for p in b))
