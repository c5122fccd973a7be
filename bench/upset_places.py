"""Where along its routes the ant is upset: falls and flips per km walked, by the place on the route.

    python eval_corrected.py --plan P --out runs/e.json --episodes-out runs/e.npz
    python bench/upset_places.py --plan P --episodes runs/e.npz --figure runs/upsets.png

No simulation: it reads an evaluation's saved episodes and the plan its routes came from. Each route
is the polyline from the layout's start through its waypoints. An episode walked it up to where it
arrived (the whole route), or else up to the projection of its final xy on the route; an upset
episode (fell, or ended on its back) that had not arrived was upset at that projection, since a
fallen episode ends and a turned-over ant stays where it turned. Those metres and upsets are binned by
the place on the route, four ways: the distance along the route to its nearest turn (a waypoint
where the heading changes by at least `--turn-degrees`), the clearance from the nearest wall, the
leg's heading off the nearest axis, and the distance from the start; `--min-clearance` keeps only
what happened away from the walls. Upsets after arrival (holding the cell) are counted apart, and
the arrived episodes give the median arrival step and speed along the route (its length over the
time to arrive). First it splits the DEM by how the episodes ended (`dem_parts`); last come the
upsets per turn by the heading turned from and the side turned to (`turn_table`, which
`bench/turn_stability.py` uses on the open floor).
Prints the tables; `--out` writes them as JSON,
`--figure` draws the upset points on the layout over the routes.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from bench.compare_episodes import load_episodes
from envs import Layout, UserError, run_cli
from envs.ground_truth import wall_clearance
from envs.layout import layout_from_dict
from envs.turns import HEADINGS, SIDES, TURN_DEGREES, route_turns
from envs.validation import check_args
from eval_corrected import load_plan
from route_following import route_legs, routes_from_plan
from policy import atomic_write

STEP = 0.05  # m of route each sampled point stands for
STEP_S = 0.05  # s per env step (envs/model.py: FRAME_SKIP physics steps of 0.01 s)
TURN_BINS = (0.0, 0.5, 1.0, 2.0, 4.0, np.inf)  # m along the route to the nearest turn
CLEARANCE_BINS = (-np.inf, 0.5, 1.0, 1.5, 2.5, np.inf)  # m from the nearest wall surface
# Degrees between a leg's heading and the nearest of the x and y axes (0: along an axis, 45: diagonal).
# The ant's symmetries (envs/symmetry.py) map the axes onto each other, so a route's frame leaves it alone.
AXIS_BINS = (0.0, 10.0, 35.0, 45.01)
ALONG_BINS = (0.0, 5.0, 15.0, 30.0, np.inf)  # m from the start along the route
TURN_WINDOW = 1.0  # m either side of a turn (of 60 degrees or more) whose upsets are the turn's, as in bench/turn_stability.py


@dataclass
class Args:
    plan: str
    """the plan whose routes were evaluated (`dijkstra_planner.py --out`)"""
    episodes: str
    """that evaluation's `eval_corrected.py --episodes-out` file"""
    turn_degrees: float = 30.0
    """a waypoint where the route's heading changes by at least this much is a turn"""
    min_clearance: float = -np.inf
    """count only the metres, and the upsets, at least this far (m) from every wall: the tables away
    from the walls"""
    out: str | None = None
    """JSON of the tables"""
    figure: str | None = None
    """PNG of the upset points on the layout"""


def sample_route(start, waypoints: np.ndarray, turn_degrees: float):
    """A route's polyline cut into STEP m pieces: their middles (n, 2), their distance along the route (n,), to
    its nearest turn along the route (n,; inf without turns) and their leg's angle off the nearest axis
    (n,; degrees, 0..45), and the turn points (t, 2)."""
    poly = np.vstack([start, waypoints])
    seg = np.diff(poly, axis=0)
    length = np.linalg.norm(seg, axis=1)
    keep = length > 1e-9
    poly, seg, length = np.vstack([poly[:1], poly[1:][keep]]), seg[keep], length[keep]
    cum = np.concatenate([[0.0], np.cumsum(length)])
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    change = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
    turns = np.flatnonzero(np.degrees(change) >= turn_degrees) + 1  # vertex indices into poly
    s = np.arange(STEP / 2, max(cum[-1], STEP), STEP)      # the middles of STEP-long pieces of the route
    pts = np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=1)
    to_turn = (np.abs(s[:, None] - cum[turns][None, :]).min(axis=1) if len(turns)
               else np.full(len(s), np.inf))
    off_axis = np.degrees(heading) % 90.0
    off_axis = np.minimum(off_axis, 90.0 - off_axis)
    leg = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    return pts, s, to_turn, off_axis[leg], poly[turns]


def along(pts: np.ndarray, s: np.ndarray, xy: np.ndarray) -> float:
    """Distance along the route (m) of its sampled point nearest to `xy` (2,)."""
    return float(s[np.argmin(np.linalg.norm(pts - xy, axis=1))])


def upset_places(layout: Layout, plan: dict, ep: dict[str, np.ndarray], turn_degrees: float,
                 min_clearance: float = -np.inf) -> dict:
    """Upsets and metres walked per bin (module docstring) over an evaluation's episodes `ep`
    (`load_episodes`: cells (n, 2), arrival / fell / flipped (n, k), final_xy (n, k, 2)) of `plan`'s
    routes. Returns the counts, `tables` {binning: rows of from, to, km, upsets, per_km}, the
    `turn_table` (all the metres, whatever `min_clearance`), the upset points (u, 2) and the routes' turn points (t, 2) in metres; over the arrived episodes, the
    median arrival step and the median of route length / time to arrive (m/s)."""
    routes = {r.cell: r for r in routes_from_plan(plan)}
    cells = [tuple(c) for c in ep["cells"].tolist()]
    missing = [c for c in cells if c not in routes]
    if missing:
        raise UserError(f"{len(missing)} evaluated cells (first {missing[0]}) have no route in the plan: "
                        "give the plan the evaluation was run on")
    upset = ep["fell"] | ep["flipped"]
    arrived = ep["arrival"] >= 0
    edges = {"turn": TURN_BINS, "clearance": CLEARANCE_BINS, "axis": AXIS_BINS, "along": ALONG_BINS}
    exposure = {name: np.zeros(len(e) - 1) for name, e in edges.items()}
    upsets = {k: np.zeros_like(v) for k, v in exposure.items()}
    points, turn_points, held_upsets, route_metres, speeds, arrival_steps = [], [], 0, 0.0, [], []
    for i, cell in enumerate(cells):
        pts, s, to_turn, off_axis, turns = sample_route(np.asarray(layout.start), routes[cell].waypoints,
                                                        turn_degrees)
        turn_points.append(turns)
        length = float(route_legs(layout.start, routes[cell].waypoints).sum())
        clearance = wall_clearance(layout, pts)
        counted = clearance >= min_clearance
        bins = {name: np.digitize(v, edges[name][1:-1]) for name, v in
                (("turn", to_turn), ("clearance", clearance), ("axis", off_axis), ("along", s))}
        for k in range(ep["arrival"].shape[1]):
            if arrived[i, k]:
                reach = s[-1]
                held_upsets += int(upset[i, k])
                arrival_steps.append(int(ep["arrival"][i, k]))
                speeds.append(length / max(ep["arrival"][i, k] * STEP_S, STEP_S))
            else:
                reach = along(pts, s, ep["final_xy"][i, k])
            walked = (s <= reach) & counted
            route_metres += walked.sum() * STEP
            for name, b in bins.items():
                exposure[name] += np.bincount(b[walked], minlength=len(exposure[name])) * STEP
            j = min(np.searchsorted(s, reach), len(s) - 1)
            if upset[i, k] and not arrived[i, k] and counted[j]:
                for name, b in bins.items():
                    upsets[name][b[j]] += 1
                points.append(pts[j])
    tables = {}
    for name, e in edges.items():
        rows = []
        for b in range(len(e) - 1):
            km = exposure[name][b] / 1000.0
            rows.append({"from": float(e[b]), "to": float(e[b + 1]), "km": km,
                         "upsets": int(upsets[name][b]), "per_km": upsets[name][b] / km if km > 0 else None})
        tables[name] = rows
    return {"episodes": int(upset.size), "upset_before_arrival": len(points), "upset_after_arrival": held_upsets,
            "km_walked": route_metres / 1000.0, "turn_degrees": turn_degrees,
            "arrival_step_median": float(np.median(arrival_steps)) if arrival_steps else None,
            "route_speed_median": float(np.median(speeds)) if speeds else None,
            "min_clearance": None if np.isinf(min_clearance) else min_clearance, "tables": tables,
            "turn_table": turn_table(layout.start, [routes[c].waypoints for c in cells], arrived, upset,
                                     ep["final_xy"], TURN_WINDOW),
            "points": np.asarray(points).reshape(-1, 2), "turn_points": np.vstack(turn_points + [np.empty((0, 2))])}


def tally(start, waypoints: np.ndarray, arrived: np.ndarray, upset: np.ndarray, final_xy: np.ndarray,
          window: float, passes: np.ndarray, turn_upsets: np.ndarray, metres: np.ndarray,
          leg_upsets: np.ndarray) -> None:
    """Add one route's walks (arrived, upset (N,), final_xy (N, 2)) to the counts: passes and upsets
    per turn type (4, 2: heading, left/right), metres and upsets per heading (4,). An upset before
    arrival within `window` m of a turn (`envs.turns.route_turns`) is the turn's, else its leg's; a
    turn is passed once the walk is `window` m past it (or went down within its window); a leg's
    metres count outside the windows."""
    pts, s = sample_route(np.asarray(start), waypoints, TURN_DEGREES)[:2]
    turns = route_turns(np.vstack([start, waypoints]))
    heading = turns["leg_heading"][np.clip(np.searchsorted(turns["leg_start"], s, side="right") - 1, 0,
                                            len(turns["leg_heading"]) - 1)]
    at = turns["at"]
    near = np.abs(s[:, None] - at[None, :]).min(axis=1) <= window if len(at) else np.zeros(len(s), dtype=bool)
    for k in range(len(arrived)):
        reach = s[-1] if arrived[k] else along(pts, s, final_xy[k])
        walked = s <= reach
        np.add.at(metres, heading[walked & ~near], STEP)
        for t, (h, side) in enumerate(zip(turns["heading"], turns["side"])):
            if reach >= at[t] + window:
                passes[h, side] += 1
        if upset[k] and not arrived[k]:
            j = int(np.argmin(np.abs(at - reach))) if len(at) else -1
            if j >= 0 and abs(at[j] - reach) <= window:
                passes[turns["heading"][j], turns["side"][j]] += reach < at[j] + window
                turn_upsets[turns["heading"][j], turns["side"][j]] += 1
            else:
                leg_upsets[heading[min(np.searchsorted(s, reach), len(s) - 1)]] += 1


def turn_table(start, waypoints: list[np.ndarray], arrived: np.ndarray, upset: np.ndarray, final_xy: np.ndarray,
               window: float) -> dict:
    """`tally` over routes (each's waypoints (k, 2) from `start`) walked N times each (arrived, upset
    (U, N), final_xy (U, N, 2)): {"turns": {"<heading> <side>": passes, upsets, per_turn}, "legs":
    {"<heading>": km, upsets, per_km}}."""
    passes, turn_upsets = np.zeros((4, 2)), np.zeros((4, 2))
    metres, leg_upsets = np.zeros(4), np.zeros(4)
    for u, w in enumerate(waypoints):
        tally(start, w, arrived[u], upset[u], final_xy[u], window, passes, turn_upsets, metres, leg_upsets)
    return {"turns": {f"{HEADINGS[h]} {side}": {"passes": int(passes[h, j]), "upsets": int(turn_upsets[h, j]),
                                                 "per_turn": turn_upsets[h, j] / max(passes[h, j], 1)}
                      for h in range(4) for j, side in enumerate(SIDES)},
            "legs": {HEADINGS[h]: {"km": metres[h] / 1000, "upsets": int(leg_upsets[h]),
                                   "per_km": leg_upsets[h] / max(metres[h] / 1000, 1e-9)} for h in range(4)}}


def print_turn_table(table: dict, window: float) -> None:
    print("| turning from | to the | passes | upsets | per 100 turns |\n|---|---|---|---|---|")
    for name, t in table["turns"].items():
        h, side = name.split()
        print(f"| {h} | {side} | {t['passes']} | {t['upsets']} | {100 * t['per_turn']:.2f} |")
    print(f"\n| heading, {window:g} m or more from a turn | km | upsets | per km |\n|---|---|---|---|")
    for name, t in table["legs"].items():
        print(f"| {name} | {t['km']:.1f} | {t['upsets']} | {t['per_km']:.2f} |")


STOOD_SHORT = 1.0  # m: an upright ant that never arrived and ended farther than this stood still on its way


def dem_parts(ep: dict[str, np.ndarray]) -> list[dict]:
    """The DEM split by how the episodes ended: per kind, its share of the episodes, their mean final
    error (m) and its part of the DEM (the kinds' parts add up to the DEM; every cell has as many
    episodes). The kinds: upset (fell or on its back at the end) before arriving, upset after
    arriving, upright and never arrived beyond STOOD_SHORT m of the cell's centre (stood still on its
    way: the mean action's fixed points) or within it, and arrived."""
    if "targets" not in ep:
        raise UserError("the episodes file has no targets: write it again with eval_corrected.py --episodes-out")
    err = np.linalg.norm(ep["final_xy"] - ep["targets"][:, None, :], axis=2)
    arrived, upset = ep["arrival"] >= 0, ep["fell"] | ep["flipped"]
    kinds = {"upset before arriving": upset & ~arrived, "upset after arriving": upset & arrived,
             f"upright, never arrived, over {STOOD_SHORT:g} m off": ~upset & ~arrived & (err > STOOD_SHORT),
             f"upright, never arrived, within {STOOD_SHORT:g} m": ~upset & ~arrived & (err <= STOOD_SHORT),
             "arrived, upright": ~upset & arrived}
    return [{"kind": name, "share": float(m.mean()), "mean_error": float(err[m].mean()) if m.any() else None,
             "dem_part": float(err[m].sum() / err.size)} for name, m in kinds.items()]


def print_tables(res: dict) -> None:
    where = "" if res["min_clearance"] is None else f" at least {res['min_clearance']:g} m from the walls"
    print("| how the episode ended | share of episodes | mean final error | part of the DEM |\n|---|---|---|---|")
    for r in res["dem_parts"]:
        err = "-" if r["mean_error"] is None else f"{r['mean_error']:.2f} m"
        print(f"| {r['kind']} | {100 * r['share']:.2f}% | {err} | {r['dem_part']:.3f} |")
    print(f"| all | 100% | | {sum(r['dem_part'] for r in res['dem_parts']):.3f} |\n")
    print(f"{res['episodes']} episodes, {res['km_walked']:.1f} km of route walked before arrival{where}; "
          f"upset before arriving: {res['upset_before_arrival']} "
          f"({res['upset_before_arrival'] / max(res['km_walked'], 1e-9):.2f} per km), "
          f"after: {res['upset_after_arrival']}")
    if res["arrival_step_median"] is not None:
        print(f"arrived episodes: median arrival step {res['arrival_step_median']:.0f}, median speed along the "
              f"route (its length over the time to arrive) {res['route_speed_median']:.2f} m/s")
    heads = {"turn": f"along the route to the nearest turn (>= {res['turn_degrees']:g} deg), m",
             "clearance": "clearance from the nearest wall, m",
             "axis": "the leg's heading off the nearest axis, deg",
             "along": "along the route from the start, m"}
    for name, rows in res["tables"].items():
        print(f"\n| {heads[name]} | km walked | upsets | per km |\n|---|---|---|---|")
        for r in rows:
            per = "-" if r["per_km"] is None else f"{r['per_km']:.2f}"
            print(f"| {r['from']:g} to {r['to']:g} | {r['km']:.1f} | {r['upsets']} | {per} |")


def plot_upsets(layout: Layout, res: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plotting import draw_layout
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_layout(ax, layout)
    t = res["turn_points"]
    ax.scatter(t[:, 0], t[:, 1], s=4, c="tab:blue", alpha=0.15, lw=0, label="the routes' turns")
    p = res["points"]
    ax.scatter(p[:, 0], p[:, 1], s=9, c="tab:red", alpha=0.6, lw=0, label="upset before arriving")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("plan", "episodes"), outputs=("out", "figure"))
    plan = load_plan(args.plan)
    layout = layout_from_dict(plan["layout"], f"plan {args.plan}")
    ep = load_episodes(args.episodes)
    res = upset_places(layout, plan, ep, args.turn_degrees, args.min_clearance)
    res["dem_parts"] = dem_parts(ep)
    print_tables(res)
    print(f"\nby the heading turned from and the side turned to (a turn's upsets: within {TURN_WINDOW:g} m of it; "
          "bench/turn_stability.py measures the same on the open floor)\n")
    print_turn_table(res["turn_table"], TURN_WINDOW)
    if args.out:
        out = {k: v for k, v in res.items() if k not in ("points", "turn_points")}
        out.update(plan=args.plan, episodes=args.episodes)
        atomic_write(Path(args.out), lambda tmp: Path(tmp).write_text(json.dumps(out, indent=1)))
        print(f"wrote {args.out}")
    if args.figure:
        plot_upsets(layout, res, Path(args.figure), f"{layout.name}: where the ant was upset ({args.episodes})")
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    run_cli(main)
