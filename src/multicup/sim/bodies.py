"""PyBullet bodies from object specs: primitives, meshes, URDF models, and the open vessels (mugs, bowls).

:func:`create_object_body` is the one place where a dynamic object body is created, for the synthetic
scenes and the picking cell alike. Specs come from :mod:`multicup.sim.object_specs` (the scene families) and
:mod:`multicup.sim.object_sets` (the picking cell's sets). Sizes in metres, masses in kilograms, poses
in the world frame with ``quaternion_xyzw``.
"""

from __future__ import annotations

import math

import numpy as np

from multicup.errors import InputError
from multicup.geometry.rotations import rotation_to_quaternion_xyzw
from multicup.sim.bullet_client import SimClient
from multicup.sim.object_specs import ObjectSpec, bevelled_box_mesh, mesh_to_obj, unit_sphere_mesh

#: Shapes built from a compound of boxes on a disc (:func:`vessel_parts`).
VESSEL_SHAPES = ("mug", "bowl")


def create_object_body(client: SimClient, spec: ObjectSpec, position, quaternion_xyzw) -> int:
    """Create a dynamic body for ``spec`` at a world pose; returns its PyBullet body id.

    Shapes: ``box``, ``sphere``, ``cylinder``, ``ellipsoid`` (a mesh), ``urdf`` (a model file) and the
    vessels ``mug`` and ``bowl`` (:func:`vessel_parts`).
    """
    if spec.shape in VESSEL_SHAPES:
        return _create_vessel_body(client, spec, position, quaternion_xyzw)
    p, cid = client.p, client.id
    sx, sy, sz = spec.size_m
    if spec.shape == "urdf":
        with client.silenced():
            body = p.loadURDF(
                spec.urdf_path, list(position), list(quaternion_xyzw),
                flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES, physicsClientId=cid,
            )
        p.changeDynamics(body, -1, mass=spec.mass_kg, physicsClientId=cid)
    else:
        rgba = list(spec.rgba)
        if spec.shape == "box" and spec.bevel_m > 0:
            # a mesh per body, as for the ellipsoid (the EGL renderer caches meshes by file name)
            verts, idx = bevelled_box_mesh(spec.size_m, spec.bevel_m)
            obj = client.mesh_file(mesh_to_obj(verts, idx))
            col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_MESH, fileName=obj, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "box":
            half = [sx / 2, sy / 2, sz / 2]
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "sphere":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=sx / 2, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=sx / 2, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=sx / 2, height=sz, physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=sx / 2, length=sz, rgbaColor=rgba, physicsClientId=cid)
        elif spec.shape == "ellipsoid":
            # The scale is baked into the vertices and every ellipsoid gets its own file: the EGL
            # renderer caches meshes by file name and would reuse the first one's meshScale.
            verts, idx = unit_sphere_mesh()
            verts = verts * (np.array(spec.size_m) / 2)
            obj = client.mesh_file(mesh_to_obj(verts, idx))
            col = p.createCollisionShape(p.GEOM_MESH, vertices=verts.tolist(), physicsClientId=cid)
            vis = p.createVisualShape(p.GEOM_MESH, fileName=obj, rgbaColor=rgba, physicsClientId=cid)
        else:
            raise InputError(f"unknown object shape {spec.shape!r}")
        body = p.createMultiBody(spec.mass_kg, col, vis, list(position), list(quaternion_xyzw), physicsClientId=cid)
    p.changeDynamics(
        body, -1, lateralFriction=spec.friction, rollingFriction=0.002, spinningFriction=0.002, physicsClientId=cid
    )
    return body


def vessel_parts(spec: ObjectSpec) -> list[tuple[str, list[float], list[float], list[float]]]:
    """The parts of a mug or bowl: an open shell of 14 slabs (5 mm thick) on a disc, a mug also with a
    handle, in the body frame (origin near the centre of mass, axis z).

    Returns
    -------
    list of (geom, size, position, quaternion_xyzw)
        ``geom`` is ``"cyl"`` (size: radius, length, 0) or ``"box"`` (size: half extents), metres.
    """
    t, n = 0.005, 14
    sx, sy, h = spec.size_m
    if spec.shape == "mug":
        r_bot = r_top = sy / 2
    else:
        r_top, r_bot = sx / 2, 0.35 * sx / 2
    parts = [("cyl", [r_bot, t, 0.0], [0.0, 0.0, t / 2], [0, 0, 0, 1])]
    beta = math.atan2(r_top - r_bot, h)
    length = math.hypot(r_top - r_bot, h)
    r_mid = (r_top + r_bot) / 2
    half_w = math.pi * max(r_top, r_bot) / n * 1.05
    for i in range(n):
        th = 2 * math.pi * i / n
        Rz = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
        Ry = np.array([[math.cos(beta), 0, math.sin(beta)], [0, 1, 0], [-math.sin(beta), 0, math.cos(beta)]])
        pos = [(r_mid - t / 2 * math.cos(beta)) * math.cos(th), (r_mid - t / 2 * math.cos(beta)) * math.sin(th), h / 2]
        parts.append(("box", [t / 2, half_w, length / 2], pos, rotation_to_quaternion_xyzw(Rz @ Ry).tolist()))
    if spec.shape == "mug":
        parts.append(("box", [0.006, 0.006, 0.3 * h], [r_top + 0.012, 0.0, 0.5 * h], [0, 0, 0, 1]))
        parts.append(("box", [0.008, 0.006, 0.005], [r_top + 0.005, 0.0, 0.8 * h], [0, 0, 0, 1]))
        parts.append(("box", [0.008, 0.006, 0.005], [r_top + 0.005, 0.0, 0.2 * h], [0, 0, 0, 1]))
    # centre the parts on their (area-weighted, roughly) centroid so that the body origin is near the COM
    com_z = 0.35 * h if spec.shape == "mug" else 0.3 * h
    return [(g, e, [x, y, z - com_z], q) for g, e, (x, y, z), q in parts]


def _create_vessel_body(client: SimClient, spec: ObjectSpec, position, quaternion_xyzw) -> int:
    p, cid = client.p, client.id
    parts = vessel_parts(spec)
    types = [p.GEOM_CYLINDER if g == "cyl" else p.GEOM_BOX for g, *_ in parts]
    radii = [e[0] if g == "cyl" else 0.0 for g, e, *_ in parts]
    lengths = [e[1] if g == "cyl" else 0.0 for g, e, *_ in parts]
    halves = [[0, 0, 0] if g == "cyl" else e for g, e, *_ in parts]
    pos = [q for _, _, q, _ in parts]
    orn = [q for *_, q in parts]
    col = p.createCollisionShapeArray(types, radii=radii, lengths=lengths, halfExtents=halves,
                                      collisionFramePositions=pos, collisionFrameOrientations=orn, physicsClientId=cid)
    vis = p.createVisualShapeArray(types, radii=radii, lengths=lengths, halfExtents=halves, visualFramePositions=pos,
                                   visualFrameOrientations=orn, physicsClientId=cid)
    body = p.createMultiBody(spec.mass_kg, col, vis, list(position), list(quaternion_xyzw), physicsClientId=cid)
    p.changeVisualShape(body, -1, rgbaColor=list(spec.rgba), physicsClientId=cid)
    p.changeDynamics(body, -1, lateralFriction=spec.friction, rollingFriction=0.002, spinningFriction=0.002, physicsClientId=cid)
    return body
