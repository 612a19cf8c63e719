"""2-D convex polygons of the support area (feet positions in the ground plane) [m].

Pure geometry, shared by the dynamic QP (:mod:`wbc.qp_tasks`) and the kinematic IK
(:mod:`wbc.ik_tasks`): points are ``(x, y)`` tuples in odom; hulls are counter-clockwise.
"""

from __future__ import annotations

import math


def shrink_polygon(pts: list[tuple[float, float]], margin: float) -> list[tuple[float, float]]:
    """Move each vertex of a convex polygon toward its centroid by ``margin`` [m]."""
    cx = sum(p[0] for p in pts) / len(pts)
    cy = sum(p[1] for p in pts) / len(pts)
    out = []
    for x, y in pts:
        dx, dy = x - cx, y - cy
        d = math.hypot(dx, dy)
        k = max(d - margin, 0.0) / d if d > 1e-9 else 0.0
        out.append((cx + k * dx, cy + k * dy))
    return out


def convex_hull(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Counter-clockwise convex hull of 2-D points (monotone chain)."""
    p = sorted(set(pts))
    if len(p) <= 2:
        return p

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for q in p:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list = []
    for q in reversed(p):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return lower[:-1] + upper[:-1]


def project_into_polygon(
    x: float, y: float, poly: list[tuple[float, float]]
) -> tuple[float, float, float]:
    """Nearest point of a CCW convex polygon to (x, y), and the distance outside (0 inside)."""
    n = len(poly)
    inside = True
    for i in range(n):
        ax, ay = poly[i]
        bx, by = poly[(i + 1) % n]
        if (bx - ax) * (y - ay) - (by - ay) * (x - ax) < 0.0:
            inside = False
            break
    if inside:
        return x, y, 0.0
    best = (x, y, math.inf)
    for i in range(n):
        ax, ay = poly[i]
        bx, by = poly[(i + 1) % n]
        ex, ey = bx - ax, by - ay
        ll = ex * ex + ey * ey
        s = 0.0 if ll < 1e-12 else min(max(((x - ax) * ex + (y - ay) * ey) / ll, 0.0), 1.0)
        px, py = ax + s * ex, ay + s * ey
        d = math.hypot(x - px, y - py)
        if d < best[2]:
            best = (px, py, d)
    return best
