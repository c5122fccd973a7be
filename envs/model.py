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
WALL_BIT = 2              # contype/conaffinity bit of the walls (the floor's is 1)
# The ant's geoms that meet walls, as in QDax's AntTrap / AntMaze, whose collide_include pairs
# the walls with "$ Torso" and the four shins "$ Body 4/7/10/13" only (Brax v1's ant has no hip
# stubs, and its thighs "Aux 1-4" pass through walls). Every ant geom still meets the floor.
WALL_COLLIDERS = ("torso_geom", "left_ankle_geom", "right_ankle_geom", "third_ankle_geom", "fourth_ankle_geom")
WALL_SENSOR_PREFIX = "touch_"   # one contact sensor per wall or box geom: the count of its contacts


def build_model(layout: Layout, integrator: str = "euler") -> mujoco.MjModel:
    """Compile the ant and the layout's walls into one model.

    Walls get contype = conaffinity = WALL_BIT, and the ant's `WALL_COLLIDERS` that bit in their
    contype too, so that walls meet the torso and the shins (the ant's geoms have conaffinity 0 and
    only touch geoms whose conaffinity matches their contype; all keep bit 1 for the floor). Each
    wall and box has a contact sensor (`WALL_SENSOR_PREFIX` + its name) that counts its contacts, so
    that a batch of simulations reports wall contacts in `sensordata` without per-simulation Python;
    sensors do not feed back into the dynamics. The integrator is Euler by default: about 5x faster than ant.xml's RK4 here, and stable at dt = 0.01 (README, "Physics").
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
            contype=WALL_BIT, conaffinity=WALL_BIT, rgba=WALL_RGBA)
    for k, b in enumerate(layout.boxes):
        spec.worldbody.add_geom(
            name=f"box_{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[b.half_size[0], b.half_size[1], 0.5 * b.height],
            pos=[b.center[0], b.center[1], 0.5 * b.height], contype=WALL_BIT, conaffinity=WALL_BIT, rgba=WALL_RGBA)
    for name in WALL_COLLIDERS:
        geom = spec.geom(name)
        geom.contype = int(geom.contype) | WALL_BIT
    for name in [f"wall_{k}" for k in range(len(layout.walls))] + [f"box_{k}" for k in range(len(layout.boxes))]:
        spec.add_sensor(name=WALL_SENSOR_PREFIX + name, type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=mujoco.mjtObj.mjOBJ_GEOM, objname=name, intprm=[1, 0, 1])   # data "found", num 1
    torso = spec.body("torso")
    torso.pos = [layout.start[0], layout.start[1], torso.pos[2]]
    return spec.compile()
