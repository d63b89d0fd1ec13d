"""The Pareto front of (cost, error) points: what the bench tables mark and the plots ring."""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["pareto_front"]


def pareto_front(points: Sequence[Sequence[float]]) -> list[int]:
    """Indices (ascending) of the points (cost, error) not dominated by any other; both axes minimised.

    Point a dominates b when a ≤ b on both axes and a < b on at least one. Points with a NaN
    coordinate are never on the front; duplicates are all kept.
    """
    pts = [(float(x), float(y)) for x, y in points]
    front = []
    for i, (x, y) in enumerate(pts):
        if math.isnan(x) or math.isnan(y):
            continue
        dominated = False
        for j, (u, v) in enumerate(pts):
            if j == i or math.isnan(u) or math.isnan(v):
                continue
            if u <= x and v <= y and (u < x or v < y):
                dominated = True
                break
        if not dominated:
            front.append(i)
    return front
