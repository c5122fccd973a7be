"""Render the ant following a plan to a cell: a top view of the route beside a chase camera.

    MUJOCO_GL=egl python render.py --plan results/plan_ant_trap.json            # farthest reached cell
    MUJOCO_GL=egl python render.py --plan results/plan_ant_maze.json --cell 30 35 --camera chase

Walls are drawn by MuJoCo; into the scene go the planned route (yellow line through its white
waypoints), the cell it leads to (red), the goal the route follower hands the policy at that step
(orange) and the torso's track so far (blue). Each view is `--width` x `--height`; `--camera both` puts
them side by side. The video is an animated WebP (a GIF of these frames would be several times larger;
`--out x.gif` writes one). MuJoCo's offscreen renderer needs an OpenGL backend: on a machine without a
display set MUJOCO_GL=egl (Mesa software EGL, about 6 frames/s at 640x480 on one core) or MUJOCO_GL=osmesa.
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
from eval_corrected import open_plan  # noqa: E402
from route_following import PASS_RADIUS, Route, RouteController, route_of_cell  # noqa: E402
from policy import atomic_write  # noqa: E402


@dataclass
class Args:
    plan: str = "results/plan_ant_trap.json"
    cell: tuple[int, int] | None = None
    """target cell (i j); default: the reached cell farthest along the plan"""
    ckpt: str | None = None
    """default: the plan's checkpoint"""
    camera: Literal["both", "top", "chase"] = "both"
    """top view of the route, chase camera, or both side by side"""
    out: str | None = None
    """default: video_<env>.webp beside --plan (.webp or .gif)"""
    seconds: float = 20.0
    """length cap (s of simulated time)"""
    width: int = 640
    """pixels of each view"""
    height: int = 480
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


ROUTE_RGBA, WAYPOINT_RGBA, CELL_RGBA, GOAL_RGBA, TRACK_RGBA = ((1, 0.85, 0.1, 1), (1, 1, 1, 0.9), (1, 0.1, 0.1, 1),
                                                             (1, 0.5, 0, 1), (0.2, 0.5, 1, 1))


def add_marker(scene, pos, rgba, size=0.15) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([size, 0, 0]),
                        np.asarray(pos, float), np.eye(3).flatten(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def add_line(scene, points: np.ndarray, rgba, width: float = 0.05, z: float = 0.03) -> None:
    """A polyline (k, 2) m on the floor, as capsules from point to point."""
    for a, b in zip(points[:-1], points[1:]):
        if scene.ngeom >= scene.maxgeom:
            return
        if np.allclose(a, b):
            continue
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).flatten(),
                            np.asarray(rgba, np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, np.array([*a, z]), np.array([*b, z]))
        scene.ngeom += 1


def top_camera(layout, waypoints: np.ndarray, width: int, height: int) -> mujoco.MjvCamera:
    """Looking straight down on the start and the whole route, 2 m round them."""
    pts = np.vstack([waypoints, [layout.start]])
    lo, hi = pts.min(0) - 2.0, pts.max(0) + 2.0
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = [*(0.5 * (lo + hi)), 0.0]
    cam.distance = 1.3 * max(hi[0] - lo[0], (hi[1] - lo[1]) * width / height)
    cam.elevation, cam.azimuth = -90.0, 90.0
    return cam


def chase_camera(model) -> mujoco.MjvCamera:
    """Following the torso from 6 m behind and above it."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = model.body("torso").id
    cam.distance, cam.elevation, cam.azimuth = 6.0, -35.0, 90.0
    return cam


def render_route(agent, layout, route: Route, *, camera: str = "both", seconds: float = 20.0,
                 width: int = 640, height: int = 480, fps: int = 10, success_radius: float = 0.5,
                 lookahead: float = LOOKAHEAD, pass_radius: float = PASS_RADIUS, seed: int = 0) -> list[np.ndarray]:
    """Frames (H, W, 3) uint8, W = 2 `width` for "both", of one episode following `route` with the policy as
    the evaluator does: its waypoints, through its symmetry frame, with its look-ahead's corner tolerance."""
    waypoints = route.waypoints
    line = np.vstack([[layout.start], waypoints])
    sims = AntGoalSims(layout, 1, success_radius=success_radius)
    sims.model.vis.quality.offsamples = 8        # smoother edges on the checker floor
    sims.seed([seed])
    sims.reset(goals=waypoints[:1])
    renderer = make_renderer(sims.model, height, width)
    cams = {"top": [top_camera(layout, waypoints, width, height)], "chase": [chase_camera(sims.model)],
            "both": [top_camera(layout, waypoints, width, height), chase_camera(sims.model)]}[camera]
    plain = mujoco.MjvOption()
    plain.flags[mujoco.mjtVisFlag.mjVIS_TEXTURE] = 0     # seen from far above the checker floor is noise
    steps = min(layout.episode_length, int(seconds / sims.dt))
    every = max(1, round(1.0 / (fps * sims.dt)))
    controller = RouteController(agent, [route], pass_radius, lookahead)   # the evaluator's
    only = np.zeros(1, dtype=int)        # the one sim, following route 0
    controller.begin(sims, only)
    frames, track = [], [sims.xy()[0].copy()]
    try:
        for t in range(steps):
            _, _, term, _, _ = sims.step(controller.act(sims, only))
            track.append(sims.xy()[0].copy())
            if t % every == 0:
                views = []
                for cam in cams:
                    top = cam.type == mujoco.mjtCamera.mjCAMERA_FREE
                    # from above, lines and markers are sized to the view so that they stay a few pixels wide
                    s = max(1.0, cam.distance / 12.0) if top else 1.0
                    renderer.update_scene(sims.data(0), camera=cam, scene_option=plain if top else None)
                    add_line(renderer.scene, line, ROUTE_RGBA, width=0.05 * s)
                    add_line(renderer.scene, np.array(track), TRACK_RGBA, width=0.03 * s, z=0.02)
                    for w in waypoints[:-1]:
                        add_marker(renderer.scene, [*w, 0.05], WAYPOINT_RGBA, 0.1 * (s ** 0.5))
                    add_marker(renderer.scene, [*waypoints[-1], 0.1], CELL_RGBA, 0.25 * s)
                    add_marker(renderer.scene, [*sims.goals[0], 0.15], GOAL_RGBA, 0.15 * s)
                    if top:      # the ant itself is a few pixels there
                        add_marker(renderer.scene, [*track[-1], 0.6], TRACK_RGBA, 0.2 * s)
                    views.append(renderer.render().copy())
                frames.append(np.concatenate(views, axis=1))
            if term[0]:
                break
    finally:
        renderer.close()
        sims.close()
    return frames


def save_video(frames: list[np.ndarray], path: Path, fps: int) -> None:
    """An animated WebP (lossy, small), or a GIF where `path` ends in .gif."""
    from PIL import Image
    if path.suffix.lower() == ".gif":
        images = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT) for f in frames]
        atomic_write(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                      duration=int(1000 / fps), loop=0, optimize=True))
        return
    images = [Image.fromarray(f) for f in frames]
    atomic_write(path, lambda tmp: images[0].save(tmp, format="WEBP", save_all=True, append_images=images[1:],
                                                  duration=int(1000 / fps), loop=0, quality=60, method=4))


def main() -> None:
    args = check_args(tyro.cli(Args))
    torch.set_num_threads(1)
    opened = open_plan(args.plan, args.ckpt)
    layout = opened.layout
    out = Path(args.out or Path(args.plan).parent / f"video_{layout.name}.webp")
    if out.suffix.lower() not in (".webp", ".gif"):
        raise UserError(f"--out {out}: a video is written as .webp or .gif")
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
    save_video(frames, out, args.fps)
    print(f"{out}: {len(frames)} frames to cell {tuple(target['index'])} ({out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    run_cli(main)
