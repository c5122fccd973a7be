"""What an edge of the planner's graph costs, in metres (`EdgeCosts`), and the charge walks that
went down put on the edges where they did (`tally_upsets`, `hazard_penalty`).

The paper's edge weight is the edge's length, the distance between the cells' centres. Every other
rule here adds to it and is off at 0 (the `paper` recipe, planner/recipes.py):

    cost = max(h * length, h * edge_speed * t) + penalty + contact_cost * touched

with t the probe's mean time (s) over its successful trials, touched the share of its trials that
touched a wall, penalty the hazard charge, and h = 1 + off_axis_cost * |sin 2a| (a: the edge's
heading) plus turn_cost m per 90 degrees it turns from the edge into its source
(`envs.routes.heading_charge`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from envs import Layout
from envs.routes import heading_charge, segment_projection


@dataclass
class EdgeCosts:
    """The cost rules of one plan. Edges out of the start cell are measured from the start itself,
    where its probes begin, not from the cell's centre: on AntTrap the ant stands 0.53 m from that
    centre, and from the centre the ways out of the U tie, one of them a step back into it first."""
    layout: Layout
    edge_speed: float = 0.0
    """m/s: an edge walked slower than this costs edge_speed x its time; 0: off"""
    contact_cost: float = 0.0
    """m per share of the probe's trials that touched a wall; 0: off"""
    off_axis_cost: float = 0.0
    """cost factor 1 + off_axis_cost * |sin 2a| on an edge of heading a; 0: off"""
    turn_cost: float = 0.0
    """m per 90 degrees an edge turns from the edge into its source; 0: off"""
    step_dt: float = 0.05
    """s per env step"""
    penalty: dict = field(default_factory=dict)
    """{(src, dst): m} added to those edges (`hazard_penalty`)"""

    def __post_init__(self):
        self.start = tuple(int(c) for c in self.layout.cell_of(self.layout.start))
        self.start_xy = np.asarray(self.layout.start, dtype=float)

    def leaving(self, c) -> np.ndarray:
        """Where an edge out of cell `c` is measured from (m): its centre, or the start for the start cell."""
        return self.start_xy if c == self.start else self.layout.cell_center(c)

    def _charged(self, c: float, src, dst, came_from) -> float:
        """`c` (m) charged for the edge's heading and turn; `came_from` is the cell `src` was reached from."""
        if self.off_axis_cost <= 0 and self.turn_cost <= 0:
            return c
        came = None if src == self.start else self.layout.cell_center(src) - self.leaving(came_from)
        return heading_charge(c, self.layout.cell_center(dst) - self.leaving(src), came, self.off_axis_cost,
                              self.turn_cost)

    def bound(self, src, dst, came_from) -> float:
        """The edge's length (m), charged for its heading: a lower bound of its cost, known before its probe runs."""
        return self._charged(float(np.linalg.norm(self.layout.cell_center(dst) - self.leaving(src))), src, dst,
                             came_from)

    def cost(self, probe, came_from) -> float:
        """The edge's cost (m) once its probe succeeded: its length, or more if the ant was slow,
        turned off a row or column, touched a wall, or went down on walks along it."""
        src, dst = probe.src, probe.dst
        c = self.bound(src, dst, came_from)
        if self.edge_speed > 0:
            t = np.mean([n for n, ok in zip(probe.trial_steps, probe.trial_success) if ok]) * self.step_dt
            c = max(c, self._charged(self.edge_speed * float(t), src, dst, came_from))
        if self.penalty:
            c += self.penalty.get((src, dst), 0.0)
        return c + self.contact_cost * float(np.mean(probe.trial_contact)) if self.contact_cost > 0 else c


def tally_upsets(layout: Layout, cells: list[dict], res: dict, tally: dict) -> None:
    """Add walks to `tally` {(src, dst): [upsets, walks]}, keyed by the edges (cell indices) of a plan's
    paths. `res` is `route_following.evaluate_routes` of the routes to the plan cell records `cells`, in
    order. A walk counts on each edge of its path up to the one nearest to where it fell or turned over
    (its final position), and as an upset there; a walk that stayed upright counts on every edge."""
    for c, ends, upsets in zip(cells, res["final_xy"], res["fell"] | res["flipped"]):
        path = np.asarray(c["path"], dtype=float).reshape(-1, 2)
        if len(path) < 2:
            continue          # the start cell's route: no edge to blame
        index = [tuple(v) for v in layout.cell_of(path, clip=False).tolist()]      # margin cells keep theirs
        edges = list(zip(index[:-1], index[1:]))
        for xy, upset in zip(ends, upsets):
            last = int(np.argmin(segment_projection(xy, path[:-1], path[1:])[1])) if upset else len(edges) - 1
            for e in edges[:last + 1]:
                tally.setdefault(e, [0, 0])[1] += 1
            tally[edges[last]][0] += int(upset)


def hazard_penalty(tally: dict, cost: float) -> dict:
    """{edge: m} for `EdgeCosts.penalty`: -cost * ln(1 - h), h = upsets / (walks + 1) capped at 0.9,
    for the edges of the `tally_upsets` tally with upsets. Summed along a path it is cost times minus
    the log of the chance to stay upright to its end."""
    return {k: -cost * float(np.log1p(-min(u / (n + 1.0), 0.9))) for k, (u, n) in tally.items() if u}
