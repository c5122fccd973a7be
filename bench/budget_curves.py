"""Corrected coverage and DEM against env steps: one curve per baseline run, the GCRL rows as points.

    python bench/budget_curves.py --env ant_trap --runs runs/map_elites_ant_trap_0 runs/pga_me_ant_trap_0

A baseline run keeps its archive at 1, 2, 5, 10 and 20M env steps (`--snapshot-steps` of
baselines/elites.py, in runs/<run>/snapshots/); each snapshot is re-evaluated here by the corrected
protocol (eval_corrected.py) with `--num-evals` evaluations per cell. The curve ends at the run's final
archive, whose point is its row of `--table` (the release table's 50 evaluations) when that row was made
from an archive of the same env steps, and is evaluated here with `--num-evals` otherwise; a snapshot
taken at the last iteration is that archive. DCG-ME's policy archive is a point of its own row. The GCRL rows of
`--table` are drawn as points at their total cost: the policy's training (`--cost`, bench/search_cost.py)
plus the probes and walks of the row's own plan.

Writes `--out` (JSON: per method, its points: env steps, coverage, DEM, evaluations, source) and a PNG
beside it (coverage and DEM against env steps, log scale). Points already in `--out` are kept, so a
stopped run goes on where it was and a longer run adds its new snapshots only.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import tyro

import eval_corrected as ec
from baselines.elites import load_archive
from envs import UserError, load_layout, run_cli
from envs.plans import read_plan
from envs.validation import check_args, read_text
from policy import atomic_write

GCRL_PREFIX = "GCRL + Dijkstra"


@dataclass
class Args:
    env: str = "ant_trap"
    """the task: its rows of --table and --cost"""
    runs: tuple[str, ...] = ()
    """baseline run folders (runs/<method>_<env>_<seed>), each with snapshots/ and archive.safetensors"""
    num_evals: int = 10
    """evaluations per cell of each snapshot"""
    seed: int = 0
    """the evaluator's reset-noise seed (the table's: 0)"""
    table: str = "results/corrected_metrics.json"
    """the release table: the final archives' and the GCRL rows' points"""
    cost: str = "results/search_cost.json"
    """what each GCRL row spent (bench/search_cost.py)"""
    out: str | None = None
    """JSON of the points; default results/budget_curves_<env>.json, the PNG beside it"""


def read_json(path: str | Path, what: str) -> dict:
    try:
        data = json.loads(read_text(path, what))
    except json.JSONDecodeError as e:
        raise UserError(f"{what} '{path}' is not JSON ({e})") from None
    if not isinstance(data, dict):
        raise UserError(f"{what} '{path}' is not a JSON object")
    return data


def snapshot_paths(run: Path) -> list[Path]:
    """The run's final archives (archive.safetensors, then any other *_archive.safetensors such as
    DCG-ME's policy archive), then its snapshots in env-step order. The finals come first: a snapshot
    taken at the last iteration is the final archive, whose point is its table row."""
    final = run / "archive.safetensors"
    if not final.is_file():
        raise UserError(f"{run} holds no archive.safetensors (give a baseline's run folder)")
    snaps = sorted(run.glob("snapshots/archive_*.safetensors"),
                   key=lambda p: int(re.fullmatch(r"archive_(\d+)", p.stem).group(1)))
    return [final, *sorted(run.glob("*_archive.safetensors")), *snaps]


def point(method: str, env_steps: int, row: dict, source: str) -> dict:
    """One point of a curve: a table row's (or an evaluation's) coverage and DEM at `env_steps`."""
    return {"method": method, "env_steps": int(env_steps), "coverage": row["coverage"], "dem": row["dem"],
            "num_evals": row["num_evals"], "seed": row.get("seed"), "source": source}


def evaluate_archive(path: Path, num_evals: int, seed: int) -> dict:
    """Corrected coverage and DEM of one archive, as `eval_corrected.py --archive` scores it."""
    from route_following import evaluate_units
    method, layout, controller, cells, targets, radius, source, _ = ec.archive_units(
        ec.parse_args(["--archive", str(path)]))
    res = evaluate_units(controller, layout, targets, num_evals, success_radius=radius, seed=seed)
    metrics, _, _ = ec.corrected_metrics(layout, cells, res)
    return point(method, source["train_env_steps"], {**metrics, "num_evals": num_evals, "seed": seed}, str(path))


def gcrl_points(table: dict, cost: dict) -> dict:
    """Each GCRL row of the table at its total cost: the policy's training (once for every task, from
    --cost) + its own plan's probes and walks (`search_cost.planning_cost`)."""
    from bench.search_cost import planning_cost
    training = cost.get("gcrl", {}).get("training", {}).get("env_steps")
    if training is None:
        return {}
    points = {}
    for method, row in table.items():
        if not method.startswith(GCRL_PREFIX) or not row.get("plan") or not Path(row["plan"]).is_file():
            continue
        plan = planning_cost(read_plan(row["plan"]), row["plan"])
        points[method] = [point(method, training + plan["env_steps"] + plan["walk_env_steps"], row,
                                f"{method} row of the table, plan {row['plan']}")]
    return points


def plot(points: dict, env: str, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax_cov, ax_dem) = plt.subplots(1, 2, figsize=(11, 4.2))
    for method, pts in sorted(points.items()):
        x = [p["env_steps"] for p in pts]
        style = dict(marker="*", markersize=11, linestyle="none") if method.startswith(GCRL_PREFIX) else dict(marker="o")
        ax_cov.plot(x, [100 * p["coverage"] for p in pts], label=method, **style)
        ax_dem.plot(x, [float("nan") if p["dem"] is None else p["dem"] for p in pts], label=method, **style)
    for ax, label in ((ax_cov, "corrected coverage (%)"), (ax_dem, "DEM (m)")):
        ax.set_xscale("log")
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax_cov.set_yscale("log")       # the baselines' few percent and the GCRL rows' tens on one axis
    ax_cov.set_title(f"{env}: corrected coverage against budget")
    ax_dem.set_title(f"{env}: descriptor error against budget")
    ax_cov.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(png, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def write_points(out: Path, env: str, points: dict) -> None:
    atomic_write(out, lambda tmp: Path(tmp).write_text(json.dumps({"env": env, "points": points}, indent=2) + "\n"))


def describe(p: dict) -> str:
    dem = "" if p["dem"] is None else f" / {p['dem']:.2f} m"
    return f"{p['env_steps'] / 1e6:.1f}M {100 * p['coverage']:.2f}%{dem}"


def main() -> None:
    args = check_args(tyro.cli(Args), inputs=("table", "cost"), outputs=("out",))
    layout = load_layout(args.env)
    out = Path(args.out or f"results/budget_curves_{layout.name}.json")
    table = ec.read_metrics_table(args.table, "--table").get(layout.name, {})
    points: dict = read_json(out, "--out")["points"] if out.exists() else {}
    for run in map(Path, args.runs):
        for path in snapshot_paths(run):
            _, meta = load_archive(path)
            if meta["env"] != layout.name:
                raise UserError(f"{path} is a run on {meta['env']}, not --env {layout.name}")
            pts = points.setdefault(meta["method"], [])
            row = table.get(meta["method"]) if path.parent == run else None
            if row is not None and row.get("train_env_steps") == meta["env_steps"]:   # the table's current row
                pts[:] = [p for p in pts if p["env_steps"] != meta["env_steps"]]
                pts.append(point(meta["method"], meta["env_steps"], row, f"{meta['method']} row of {args.table}"))
            elif any(p["env_steps"] == meta["env_steps"] for p in pts):
                continue                  # evaluated before
            else:
                print(f"{path}: {meta['env_steps']:,} env steps, {args.num_evals} evaluations per cell")
                pts.append(evaluate_archive(path, args.num_evals, args.seed))
            pts.sort(key=lambda p: p["env_steps"])
            write_points(out, layout.name, points)   # after each point: a stopped run keeps what it evaluated
    points.update(gcrl_points(table, read_json(args.cost, "--cost")))
    write_points(out, layout.name, points)
    plot(points, layout.name, out.with_suffix(".png"))
    for method, pts in sorted(points.items()):
        print(f"{method}: " + ", ".join(map(describe, pts)))
    print(f"-> {out}, {out.with_suffix('.png')}")


if __name__ == "__main__":
    run_cli(main)
