"""The order of a mission's legs.

Explicit order words in the instruction ("first", "then", "next", "after that", "finally", ...) keep the order the
targets were named in (a target whose own clause says "first" moves to the front); otherwise FPV legs go first —
their groundings come from the FPV image at the drone's current pose, which stops being current once the drone
flies elsewhere — nearest first, then the remaining legs in the order that minimises the total flight length
(A* lengths on the obstacle map; exhaustive up to ``MAX_EXHAUSTIVE`` legs, nearest-neighbour beyond). A landing
ends the flight, so land legs go last whatever the order.
"""

from __future__ import annotations

import itertools
import math
import re

import numpy as np

from tools.navigation.paths import astar_length

ORDER_WORDS = re.compile(r"\b(first|firstly|then|next|after that|afterwards|followed by|finally|lastly|before|"
                         r"second|third|and then)\b", re.I)
LAND_WORDS = re.compile(r"\b(land|landing|touch down|set down)\b", re.I)
MAX_EXHAUSTIVE = 7


def has_order_words(instruction: str | None) -> bool:
    return bool(instruction and ORDER_WORDS.search(instruction))


def asks_to_land(instruction: str | None) -> bool:
    return bool(instruction and LAND_WORDS.search(instruction))


def explicit_order(targets: list[str], instruction: str) -> list[int]:
    """Indices of ``targets`` in the order the instruction asks for: as named, except that a target whose clause
    contains 'first' goes to the front."""
    text = instruction.lower()
    clauses = re.split(r"[,;.]|\bthen\b|\band\b|\bafter that\b|\bnext\b", text)
    first = []
    for i, t in enumerate(targets):
        key = t.lower().strip()
        key = re.sub(r"^(the|a|an)\s+", "", key)
        for c in clauses:
            if key and key in c and re.search(r"\bfirst(ly)?\b", c):
                first.append(i)
                break
    return first + [i for i in range(len(targets)) if i not in first]


def shortest_order(grid, start_xy, goals: list[np.ndarray]) -> list[int]:
    """Indices of ``goals`` in the order of the shortest flight from ``start_xy`` (A* lengths on ``grid``)."""
    pts = [start_xy] + list(goals)
    m = len(pts)
    D = np.full((m, m), math.inf)
    for a in range(m):
        for b in range(m):
            if a != b:
                D[a, b] = astar_length(grid, pts[a], pts[b]) if b > 0 else 0.0
    if len(goals) <= MAX_EXHAUSTIVE:
        best = min(itertools.permutations(range(1, m)),
                   key=lambda p: D[0, p[0]] + sum(D[p[i], p[i + 1]] for i in range(len(p) - 1)))
    else:
        best, cur, left = [], 0, set(range(1, m))
        while left:
            cur = min(left, key=lambda b: D[cur, b])
            best.append(cur)
            left.remove(cur)
    return [b - 1 for b in best]


def fpv_first_order(grid, start_xy, views: list[str], goals: list[np.ndarray]) -> list[int]:
    """FPV legs first, nearest first, while the FPV observation is current; then the shortest flight order."""
    fpv = [i for i, v in enumerate(views) if v == "fpv"]
    rest = [i for i, v in enumerate(views) if v != "fpv"]
    order, here = [], start_xy
    while fpv:
        j = min(fpv, key=lambda i: float(np.hypot(*(goals[i] - here))))
        order.append(j)
        fpv.remove(j)
        here = goals[j]
    if rest:
        order += [rest[k] for k in shortest_order(grid, here, [goals[i] for i in rest])]
    return order


def leg_order(mode: str, instruction: str | None, names: list[str], views: list[str], goals: list[np.ndarray],
              lands: list[bool], grid, start_xy) -> tuple[list[int], str]:
    """(the order of the legs as indices into the lists, why). ``mode``: 'auto' | 'as_given' | 'optimize'."""
    if mode == "as_given" or (mode == "auto" and has_order_words(instruction)):
        order = explicit_order(names, instruction) if instruction else list(range(len(names)))
        reason = ("explicit order words in the instruction: legs keep the requested order" if mode == "auto" else
                  "order as given")
    else:
        order = fpv_first_order(grid, start_xy, views, goals)
        reason = ("no order words: FPV legs first while the FPV observation is current, then the shortest flight "
                  "order" if "fpv" in views else "no order words: shortest flight order")
    return [i for i in order if not lands[i]] + [i for i in order if lands[i]], reason
