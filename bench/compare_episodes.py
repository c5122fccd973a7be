"""Two evaluations of one layout, cell by cell, from their saved episodes (no simulation).

    python eval_corrected.py --plan A --out runs/a.json --episodes-out runs/a.npz     # and the same for B
    python bench/compare_episodes.py --episodes runs/a.npz runs/b.npz --env ant_trap --figure runs/a_vs_b.png

A cell is "arrived" in an evaluation when at least half of its episodes came within the success
radius of its target at some step (`eval_corrected.corrected_metrics`' arrived cells), "upset" in an
episode that fell or ended on its back. Over the cells both evaluated: the cells arrived in one and
not the other, split by the side of the start's row they lie on (on AntTrap the two ways out of the
U), with how the losing side's episodes ended; and the cells whose descriptor error (mean distance
from the final xy to the cell's centre, m) moved most. `--figure` draws the cells won and lost on the
layout. Arrival was judged by each evaluation with its own success radius. With `--plans` (the two
plans evaluated) it also compares the routes of the cells arrived in one only.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from envs import Layout, UserError, load_layout, run_cli
from envs.validation import check_args
from eval_corrected import arrived_units, descriptor_errors, load_plan
from route_following import route_legs, routes_from_plan
from policy import atomic_write

KEYS = ("cells", "objective", "final_xy", "fell", "flipped", "arrival")


@dataclass
class Args:
    episodes: tuple[str, str]
    """the two `eval_corrected.py --episodes-out` files, A then B"""
    env: str = "ant_trap"
    """the layout both were evaluated on (name or JSON path)"""
    top: int = 10
    """how many of the cells whose descriptor error moved most to list"""
    figure: str | None = None
    """PNG of the cells arrived in one evaluation only"""
    plans: tuple[str, str] | None = None
    """the plans A and B were evaluated on: for the cells arrived in one only, their routes' mean length
    in each, and in how many the frame or the route differs; and the episodes that ended inside and that
    went down, over the cells whose route is the same in both plans and over those whose route differs"""


def load_episodes(path: str) -> dict[str, np.ndarray]:
    """An `eval_corrected.save_episodes` file as arrays, keyed by name."""
    try:
        with np.load(path, allow_pickle=False) as f:
            out = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise UserError(f"'{path}' is not an eval_corrected.py --episodes-out file ({e})") from None
    missing = [k for k in KEYS if k not in out]
    if missing:
        raise UserError(f"'{path}' lacks {', '.join(missing)}: write it with eval_corrected.py --episodes-out")
    return out


def plan_episodes(path: str, cells: list[tuple[int, int]], plan_path: str) -> dict[str, np.ndarray]:
    """`load_episodes` of an evaluation of the plan at `plan_path`, whose evaluated cells are `cells` (its
    routes' cells, in their order); any other file is refused."""
    ep = load_episodes(path)
    saved = [tuple(c) for c in ep["cells"].tolist()]
    if saved != list(cells):
        raise UserError(f"'{path}' holds {len(saved)} cells, not the {len(cells)} reached cells of '{plan_path}' "
                        "in their order: give the episodes of an evaluation of that plan")
    return ep


def per_cell(ep: dict[str, np.ndarray], layout: Layout) -> dict[tuple[int, int], dict]:
    """Per evaluated cell: arrived (bool), dem (m), upset and inside (shares of its episodes: went down,
    ended inside the cell), steps (mean arrival step)."""
    cells = [tuple(c) for c in ep["cells"].tolist()]
    arrived, dem = arrived_units(ep["arrival"]), descriptor_errors(layout, cells, ep["final_xy"])
    upset = (ep["fell"] | ep["flipped"]).mean(axis=1)
    # never arrived counts as the whole episode
    steps = np.where(ep["arrival"] >= 0, ep["arrival"], layout.episode_length).mean(axis=1)
    final_cells = layout.cell_of(ep["final_xy"].reshape(-1, 2)).reshape(ep["final_xy"].shape)
    inside = (final_cells == np.asarray(cells)[:, None]).all(axis=2).mean(axis=1)
    return {c: {"arrived": bool(arrived[u]), "dem": float(dem[u]), "upset": float(upset[u]), "steps": float(steps[u]),
                "inside": float(inside[u])} for u, c in enumerate(cells)}


def same_waypoints(a, b) -> bool:
    """Whether two `route_following.Route`s pass the same waypoints."""
    return a.waypoints.shape == b.waypoints.shape and np.allclose(a.waypoints, b.waypoints)


def same_route(a, b) -> bool:
    """Whether two `route_following.Route`s are walked alike: the same frame, corner tolerance and waypoints."""
    return a.frame == b.frame and a.corner_tolerance == b.corner_tolerance and same_waypoints(a, b)


def plan_routes(plans: tuple[str, str], cells: list) -> list[dict]:
    """Each plan's routes {cell: Route}, after checking that both have one to every cell of `cells`."""
    routes = [{r.cell: r for r in routes_from_plan(load_plan(p))} for p in plans]
    missing = [c for c in cells if c not in routes[0] or c not in routes[1]]
    if missing:
        raise UserError(f"cell {missing[0]} has no route in one of --plans: give the plans the evaluations ran on")
    return routes


def compare_by_route(a: dict, b: dict, routes: list[dict], cells: list) -> str:
    """Over the cells whose route is the same in both plans, and over those whose route differs: the
    share of episodes that ended inside the cell and that went down, in A and in B."""
    same = {c: same_route(routes[0][c], routes[1][c]) for c in cells}
    lines = []
    for name, group in (("same route", [c for c in cells if same[c]]), ("other route", [c for c in cells if not same[c]])):
        if group:
            inside, upset = ([100 * np.mean([x[c][k] for c in group]) for x in (a, b)] for k in ("inside", "upset"))
            lines.append(f"{name}: {len(group)} cells; episodes ended inside A {inside[0]:.1f}%, B {inside[1]:.1f}%; "
                         f"upset A {upset[0]:.1f}%, B {upset[1]:.1f}%")
    return "\n".join(lines)


def compare_routes(routes: list[dict], cells: list, layout: Layout) -> str:
    """For `cells`, the two plans' (`plan_routes`) mean route length (m) and how many routes differ, in
    frame or waypoints."""
    length = [np.mean([route_legs(layout.start, r[c].waypoints).sum() for c in cells]) for r in routes]
    frame = sum(routes[0][c].frame != routes[1][c].frame for c in cells)
    same = sum(same_waypoints(routes[0][c], routes[1][c]) for c in cells)
    return (f"routes A {length[0]:.2f} m, B {length[1]:.2f} m on average; {frame} walked in another frame, "
            f"{len(cells) - same} on other waypoints")


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("episodes", "plans", "env"), outputs=("figure",))
    layout = load_layout(args.env)
    a, b = (per_cell(load_episodes(p), layout) for p in args.episodes)
    common = sorted(set(a) & set(b))
    print(f"A {args.episodes[0]}: {len(a)} cells, {sum(v['arrived'] for v in a.values())} arrived; "
          f"B {args.episodes[1]}: {len(b)} cells, {sum(v['arrived'] for v in b.values())} arrived; {len(common)} in both")
    routes = plan_routes(args.plans, common) if args.plans else None
    start_row = int(layout.cell_of(layout.start)[1])
    only = {}
    for name, win, lose in (("A", a, b), ("B", b, a)):
        cells = [c for c in common if win[c]["arrived"] and not lose[c]["arrived"]]
        only[name] = cells
        below = sum(c[1] < start_row for c in cells)
        upset = np.mean([lose[c]["upset"] for c in cells]) if cells else 0.0
        print(f"arrived in {name} only: {len(cells)} cells ({below} below the start's row, {len(cells) - below} "
              f"at or above); there the other's episodes were upset in {100 * upset:.1f}% of them")
        if cells:
            steps = [np.mean([x[c]["steps"] for c in cells]) for x in (a, b)]
            print(f"  mean arrival step there (never: {layout.episode_length}): A {steps[0]:.0f}, B {steps[1]:.0f}"
                  + (f"; {compare_routes(routes, cells, layout)}" if routes else ""))
    moved = sorted(common, key=lambda c: abs(b[c]["dem"] - a[c]["dem"]), reverse=True)[:args.top]
    print("cells whose descriptor error moved most (A -> B, m): " + ", ".join(
        f"{tuple(np.round(layout.cell_center(c), 2).tolist())} {a[c]['dem']:.2f} -> {b[c]['dem']:.2f}" for c in moved))
    dem_a, dem_b = (np.mean([x[c]["dem"] for c in common]) for x in (a, b))
    print(f"DEM over the cells in both: A {dem_a:.2f}, B {dem_b:.2f}")
    if routes:
        print(compare_by_route(a, b, routes, common))
    if args.figure:
        draw(layout, only, args.episodes, Path(args.figure))
        print(f"-> {args.figure}")


def draw(layout: Layout, only: dict[str, list], names: tuple[str, str], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from plotting import draw_layout
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    for (name, cells), colour, label in zip(only.items(), ("tab:blue", "tab:red"), names):
        if cells:
            xy = np.array([layout.cell_center(c) for c in cells])
            ax.scatter(xy[:, 0], xy[:, 1], s=14, marker="s", c=colour, label=f"arrived in {name} only ({len(cells)}): {Path(label).name}")
    draw_layout(ax, layout)
    ax.set_xlim(layout.low[0], layout.high[0])
    ax.set_ylim(layout.low[1], layout.high[1])
    if any(only.values()):
        ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{layout.name}: cells arrived at in one evaluation only", fontsize=9)
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


if __name__ == "__main__":
    run_cli(main)
