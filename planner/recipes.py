"""Named planner settings: a recipe is one object that says how the archive is mapped and how the
evaluator then follows the plan's routes.

    python dijkstra_planner.py --env ant_trap --recipe paper      # the paper's rule
    python dijkstra_planner.py --env ant_trap --recipe trap       # the trap's shipped plan
    python dijkstra_planner.py --env ant_trap --recipe paper --frames all   # a flag overrides its recipe

A recipe fills the planner's `Args` (`Recipe.apply`); every field it leaves out keeps the default
recipe's value. The plan records its recipe, and `eval_corrected.py` follows it by the recipe's
`route_following.FOLLOW_RULES` entry unless told another with its own `--recipe`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

from envs.routes import CORNER_TOLERANCE


@dataclass(frozen=True)
class Recipe:
    """The planner's settings a recipe names (the option of the same name in `dijkstra_planner.Args`)."""
    name: str
    summary: str
    mode: str = "async"
    """when nodes are settled: "exact" one at a time (the paper's Dijkstra), "frontier", "async" """
    trials: int = 3
    """rollouts per probe: the saved state and trials - 1 jittered copies"""
    min_successes: int = 2
    """trials that must reach the neighbour for the edge to exist"""
    edge_speed: float = 0.5
    """m/s: an edge walked slower costs edge_speed x its time (planner/edge_costs.py); 0: its length"""
    contact_cost: float = 2.0
    """m added per share of the probe's trials that touched a wall; 0: off"""
    off_axis_cost: float = 0.0
    """cost factor 1 + off_axis_cost * |sin 2a| on an edge of heading a; 0: off"""
    turn_cost: float = 0.0
    """m per 90 degrees an edge turns from the edge before it; 0: off"""
    frames: tuple[str, ...] = ("r0",)
    """the ant's symmetries to plan in ("r0": the policy as it is; "all": the 8)"""
    start_seeds: int = 1
    """start states (reset noise) to plan from"""
    corner_tolerances: tuple[float, ...] = (CORNER_TOLERANCE,)
    """m: the look-ahead's corner tolerances to choose among by walking"""
    route_trials: int = 0
    """walks of every plan's route per cell that choose among the plans; 0: the cheapest route"""
    runoff_routes: int = 0
    """routes per cell walked again in a runoff; 0: off"""
    hazard_rounds: int = 0
    """plans made again with the edges where walks went down charged; 0: off"""
    within_episode: bool = False
    """keep only the cells whose path's probes took no more steps in all than the task's episode"""
    follow: str = "default"
    """how the evaluator follows the routes (`route_following.FOLLOW_RULES`)"""

    def settings(self) -> dict:
        """The planner options this recipe sets, by field name."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("name", "summary", "follow")}

    def apply(self, args):
        """`args` (a `dijkstra_planner.Args`) with this recipe's settings and its name."""
        return replace(args, recipe=self.name, **self.settings())


DEFAULT = Recipe("default", "reliable edges (3 trials, 2 must succeed), time and contact edge costs, one frame, "
                            "one start, the cheapest route per cell")
PAPER = Recipe("paper", "the paper's rule: exact Dijkstra, one trial per probe, edge cost = length, no contact "
                        "cost, one frame, one start, no route walks; the evaluator hands the waypoints one by one",
               mode="exact", trials=1, min_successes=1, edge_speed=0.0, contact_cost=0.0, follow="paper")
# The paper's rule read the other way: "only adds [a cell] ... if the agent reaches within epsilon of
# [it] before the episode timeout limit T" taken as the whole path from the start, not each probe.
PAPER_EPISODE = replace(PAPER, name="paper_episode", within_episode=True,
                        summary="the paper's rule, a cell kept only if its path's probes took no more steps in all "
                                "than the task's episode (250 on AntTrap, 3000 on AntMaze)")
TRAP = Recipe("trap", "AntTrap's shipped plan: 3 starts x the 8 symmetry frames x 2 corner tolerances, chosen by "
                      "2 walks per route and a runoff of the best 6, after one hazard round",
              frames=("all",), start_seeds=3, corner_tolerances=(0.25, 0.4), route_trials=2, runoff_routes=6,
              hazard_rounds=1, follow="trap")
MAZE = Recipe("maze", "AntMaze's shipped plan: rows and columns rather than diagonals, turns priced, one hazard "
                      "round; the evaluator samples actions where the ant stalls and holds wall-side cells off the wall",
              off_axis_cost=1.0, turn_cost=1.0, hazard_rounds=1, follow="maze")

RECIPES = {r.name: r for r in (DEFAULT, PAPER, PAPER_EPISODE, TRAP, MAZE)}
