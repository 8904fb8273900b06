"""A MuJoCo model's visible geometry as plain data, for a viewer that is not MuJoCo's (the
teleoperation page's three.js view): each geom's shape, size, colour and place on its
body, once; then, every frame, the poses of the bodies that move. Units are the
model's (m), quaternions MuJoCo's (w, x, y, z), z up."""
from __future__ import annotations

import mujoco
import numpy as np

# MuJoCo's geom types a viewer draws (a height field or mesh would need its data too)
SHAPES = {mujoco.mjtGeom.mjGEOM_PLANE: "plane", mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
          mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule", mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
          mujoco.mjtGeom.mjGEOM_BOX: "box", mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoid"}
VISIBLE_GROUPS = 3  # MuJoCo's viewer shows geom groups 0-2 by default


def _r(a):
    return [round(float(v), 6) for v in a]


def scene(model):
    """``{"geoms": [...], "bodies": [...]}``: every visible geom (a shape of ``SHAPES``,
    alpha above 0, group below ``VISIBLE_GROUPS``) as ``{"name", "shape", "size"
    (MuJoCo's: half sizes, radius, half length), "rgba", "body", "pos", "quat"}`` in its
    body's frame (the world's for ``"body": "world"``), and the names of the bodies that
    carry them and can move (their poses: :func:`poses`)."""
    geoms, moving = [], []
    for g in range(model.ngeom):
        shape = SHAPES.get(int(model.geom_type[g]))
        if shape is None or model.geom_rgba[g, 3] <= 0 or model.geom_group[g] >= VISIBLE_GROUPS:
            continue
        b = int(model.geom_bodyid[g])
        body = "world" if b == 0 else mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if b != 0 and body not in moving:
            moving.append(body)
        geoms.append({"name": mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}",
                      "shape": shape, "size": _r(model.geom_size[g]),
                      "rgba": _r(model.geom_rgba[g]), "body": body,
                      "pos": _r(model.geom_pos[g]), "quat": _r(model.geom_quat[g])})
    return {"geoms": geoms, "bodies": moving}


def poses(model, data, bodies):
    """``{body: [x, y, z, qw, qx, qy, qz]}``: the world poses of ``bodies`` now."""
    out = {}
    for name in bodies:
        b = model.body(name).id
        out[name] = _r(np.concatenate([data.xpos[b], data.xquat[b]]))
    return out
