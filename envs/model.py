"""The MuJoCo model of a layout: Gymnasium's ant body plus the layout's walls, built with MjSpec."""
from __future__ import annotations

from pathlib import Path

import gymnasium
import mujoco
import numpy as np

from envs.layout import Layout

# Gymnasium's own ant.xml (torso sphere r 0.25, 4 legs, 8 hinge motors of gear 150), loaded from
# the installed package so that the body is exactly the one Gymnasium's Ant uses.
ANT_XML = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "ant.xml"
FRAME_SKIP = 5            # control step 0.05 s = 5 physics steps of 0.01 s (Gymnasium and Brax v1)
WALL_RGBA = (0.45, 0.45, 0.55, 1.0)


def build_model(layout: Layout, integrator: str = "euler") -> mujoco.MjModel:
    """Compile the ant and the layout's walls into one model.

    Walls get contype = conaffinity = 1 so that they collide with the ant's geoms (which have
    conaffinity 0 and so only touch geoms whose conaffinity is set). The integrator is Euler by
    default: about 5x faster than ant.xml's RK4 here, and stable at dt = 0.01 (README, "Physics").
    """
    spec = mujoco.MjSpec.from_file(str(ANT_XML))
    spec.option.integrator = {
        "euler": mujoco.mjtIntegrator.mjINT_EULER,
        "rk4": mujoco.mjtIntegrator.mjINT_RK4,
        "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    }[integrator]
    # Size the (visual) floor to cover the archive; the collision plane is infinite anyway.
    floor = spec.geom("floor")
    half = 0.5 * (np.asarray(layout.high) - np.asarray(layout.low)) + 5.0
    floor.size = [float(half.max()), float(half.max()), 40.0]
    floor.pos = [*(0.5 * (np.asarray(layout.high) + np.asarray(layout.low))), 0.0]
    for k, w in enumerate(layout.walls):
        spec.worldbody.add_geom(
            name=f"wall_{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[w.radius, 0, 0],
            fromto=[w.start[0], w.start[1], w.radius, w.end[0], w.end[1], w.radius],
            contype=1, conaffinity=1, rgba=WALL_RGBA)
    for k, b in enumerate(layout.boxes):
        spec.worldbody.add_geom(
            name=f"box_{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[b.half_size[0], b.half_size[1], 0.5 * b.height],
            pos=[b.center[0], b.center[1], 0.5 * b.height], contype=1, conaffinity=1, rgba=WALL_RGBA)
    torso = spec.body("torso")
    torso.pos = [layout.start[0], layout.start[1], torso.pos[2]]
    return spec.compile()
