"""Render the ant following a plan to a cell, as a GIF (top-down or chase camera).

    MUJOCO_GL=egl python render.py --plan results/plan_ant_trap.json            # farthest reached cell
    MUJOCO_GL=egl python render.py --plan results/plan_ant_maze.json --cell 30 35 --camera chase

Walls are drawn by MuJoCo; waypoints (white) and the goal (red) are drawn into the scene. MuJoCo's
offscreen renderer needs an OpenGL backend: on a machine without a display set MUJOCO_GL=egl
(Mesa software EGL, about 7 frames/s at 320x240 on one core) or MUJOCO_GL=osmesa.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import tyro  # noqa: E402

from envs import AntGoalSims, UserError, run_cli  # noqa: E402
from envs.routes import LOOKAHEAD  # noqa: E402
from envs.validation import check_args, refuse_overwrite  # noqa: E402
from eval_corrected import PASS_RADIUS, Route, RouteController, open_plan, route_of_cell  # noqa: E402
from policy import atomic_write  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    cell: tuple[int, int] | None = None
    """target cell (i j); default: the reached cell farthest along the plan"""
    ckpt: str | None = None
    """default: the plan's checkpoint"""
    camera: Literal["top", "chase"] = "top"
    out: str | None = None
    """default: video_<env>.gif beside --plan"""
    seconds: float = 20.0
    """length cap (s of simulated time)"""
    width: int = 320
    height: int = 240
    fps: int = 10
    lookahead: float = LOOKAHEAD
    seed: int = 0


def make_renderer(model, height: int, width: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:     # no display, no EGL/OSMesa: say which backend to set
        raise UserError(f"MuJoCo could not open an OpenGL context with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
                        f"({type(e).__name__}: {e}); on a machine without a display set MUJOCO_GL=egl "
                        "(or MUJOCO_GL=osmesa), with Mesa's libEGL / libOSMesa installed") from None


def add_marker(scene, pos, rgba, size=0.15) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([size, 0, 0]),
                        np.asarray(pos, float), np.eye(3).flatten(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def render_route(agent, layout, route: Route, *, camera: str = "top", seconds: float = 20.0,
                 width: int = 320, height: int = 240, fps: int = 10, success_radius: float = 0.5,
                 lookahead: float = LOOKAHEAD, pass_radius: float = PASS_RADIUS, seed: int = 0) -> list[np.ndarray]:
    """Frames (H, W, 3) uint8 of one episode following `route` with the policy as the evaluator
    does: its waypoints, through its symmetry frame, with its look-ahead's corner tolerance."""
    waypoints = route.waypoints
    sims = AntGoalSims(layout, 1, success_radius=success_radius)
    sims.seed([seed])
    sims.reset(goals=waypoints[:1])
    renderer = make_renderer(sims.model, height, width)
    cam = mujoco.MjvCamera()
    if camera == "top":
        pts = np.vstack([waypoints, [layout.start]])
        lo, hi = pts.min(0) - 2.0, pts.max(0) + 2.0
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [*(0.5 * (lo + hi)), 0.0]
        cam.distance = 1.3 * max(hi[0] - lo[0], (hi[1] - lo[1]) * width / height)
        cam.elevation, cam.azimuth = -90.0, 90.0
    else:
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = sims.model.body("torso").id
        cam.distance, cam.elevation, cam.azimuth = 6.0, -35.0, 90.0
    steps = min(layout.episode_length, int(seconds / sims.dt))
    every = max(1, round(1.0 / (fps * sims.dt)))
    controller = RouteController(agent, [route], pass_radius, lookahead)   # the evaluator's
    only = np.zeros(1, dtype=int)        # the one sim, following route 0
    controller.begin(sims, only)
    frames = []
    try:
        for t in range(steps):
            _, _, term, _, _ = sims.step(controller.act(sims, only))
            if t % every == 0:
                renderer.update_scene(sims.data(0), camera=cam)
                for w in waypoints[:-1]:
                    add_marker(renderer.scene, [*w, 0.05], (1, 1, 1, 0.8), 0.1)
                add_marker(renderer.scene, [*waypoints[-1], 0.1], (1, 0.1, 0.1, 1), 0.25)
                frames.append(renderer.render().copy())
            if term[0]:
                break
    finally:
        renderer.close()
        sims.close()
    return frames


def save_gif(frames: list[np.ndarray], path: Path, fps: int) -> None:
    from PIL import Image
    images = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT) for f in frames]
    atomic_write(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                  duration=int(1000 / fps), loop=0, optimize=True))


def main() -> None:
    args = check_args(tyro.cli(Args))
    torch.set_num_threads(1)
    opened = open_plan(args.plan, args.ckpt)
    layout = opened.layout
    out = Path(args.out or Path(args.plan).parent / f"video_{layout.name}.gif")
    refuse_overwrite({"--plan": args.plan, "the policy checkpoint": opened.ckpt}, {"--out": out})
    reached = [c for c in opened.plan["cells"] if c["reached"]]
    if args.cell is None:
        target = max(reached, key=lambda c: c["dist"])
    else:
        target = next((c for c in reached if tuple(c["index"]) == tuple(args.cell)), None)
        if target is None:
            far = sorted(reached, key=lambda c: -c["dist"])[:10]
            raise UserError(f"cell {tuple(args.cell)} was not reached by the plan; reachable cells include "
                            + ", ".join(str(tuple(c["index"])) for c in far) + f" ({len(reached)} in all)")
    route = route_of_cell(target)        # the evaluator's reading of the cell: waypoints, frame, tolerance
    frames = render_route(opened.agent, layout, route, camera=args.camera, seconds=args.seconds,
                          width=args.width, height=args.height, fps=args.fps,
                          success_radius=opened.success_radius, lookahead=args.lookahead,
                          seed=args.seed)
    save_gif(frames, out, args.fps)
    print(f"{out}: {len(frames)} frames to cell {tuple(target['index'])} ({out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    run_cli(main)
