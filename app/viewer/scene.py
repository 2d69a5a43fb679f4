"""Robot meshes in a viser scene, built from the compiled MuJoCo model and posed by MuJoCo.

Each body becomes one viser frame; its visual geoms (capsules, boxes, spheres, cylinders,
ellipsoids and mesh geoms) hang under it at their body-relative pose. A pose update is then
one position + orientation per body, sent inside ``atomic()`` so the browser applies the whole
robot at once, and body poses come from ``mujoco.mj_kinematics`` (never hand-rolled FK).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

VISUAL_GROUPS = (0, 1, 2)  # MuJoCo's viewer shows these groups by default
MAX_MESH_FACES = 6000  # per mesh geom: keeps a G1 around 100k triangles in the browser


@dataclass
class GeomMesh:
    """One visual geom as a triangle mesh in its own frame, placed on its body."""

    body: int
    vertices: np.ndarray  # [V, 3] float32, geom frame
    faces: np.ndarray  # [F, 3] uint32
    pos: np.ndarray  # [3] geom position in the body frame
    quat: np.ndarray  # [4] wxyz, geom orientation in the body frame
    rgba: np.ndarray  # [4] in 0..1


def _primitive(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    kind = int(model.geom_type[g])
    size = model.geom_size[g]
    gt = mujoco.mjtGeom
    if kind == gt.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=float(size[0]))
    if kind == gt.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * float(size[1]), radius=float(size[0]),
                                        count=[12, 12])
    if kind == gt.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=float(size[0]), height=2 * float(size[1]),
                                         sections=16)
    if kind == gt.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size[:3])
    if kind == gt.mjGEOM_ELLIPSOID:
        sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        sphere.apply_scale(size[:3])
        return sphere
    if kind == gt.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        mesh = trimesh.Trimesh(model.mesh_vert[v0:v0 + nv], model.mesh_face[f0:f0 + nf],
                               process=False)
        if nf > MAX_MESH_FACES:
            try:
                mesh = mesh.simplify_quadric_decimation(face_count=MAX_MESH_FACES)
            except (ImportError, ValueError):  # fast-simplification missing: send it whole
                pass
        return mesh
    return None  # planes, height fields, SDFs: not part of a robot's look


def _geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    mat = int(model.geom_matid[g])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
    return np.asarray(rgba, dtype=np.float64)


def visual_geoms(model: mujoco.MjModel) -> list[GeomMesh]:
    """The geoms a person would see: visual groups, not transparent, not on the world body."""
    out: list[GeomMesh] = []
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        if body == 0 or int(model.geom_group[g]) not in VISUAL_GROUPS:
            continue
        rgba = _geom_rgba(model, g)
        if rgba[3] <= 0.01:
            continue
        mesh = _primitive(model, g)
        if mesh is None:
            continue
        out.append(GeomMesh(body=body, vertices=np.asarray(mesh.vertices, np.float32),
                            faces=np.asarray(mesh.faces, np.uint32),
                            pos=model.geom_pos[g].copy(), quat=model.geom_quat[g].copy(),
                            rgba=rgba))
    return out


class Kinematics:
    """qpos -> world poses of every body, through MuJoCo, for one robot model."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        self.free_adr = int(model.jnt_qposadr[free[0]]) if free else None

    def joint_adr(self, joint_names: Sequence[str]) -> np.ndarray:
        """qpos addresses of named hinge/slide joints (KeyError names the missing joint)."""
        adr = []
        for name in joint_names:
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise KeyError(f"robot model has no joint {name!r}")
            adr.append(int(self.model.jnt_qposadr[jid]))
        return np.asarray(adr, dtype=np.int64)

    def qpos(self, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray,
             joint_adr: np.ndarray) -> np.ndarray:
        q = self.model.qpos0.copy()
        if self.free_adr is not None:
            q[self.free_adr:self.free_adr + 3] = root_pos
            q[self.free_adr + 3:self.free_adr + 7] = root_quat
        q[joint_adr] = joint_pos
        return q

    def body_poses(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(xpos [nbody,3], xquat [nbody,4] wxyz) for one configuration."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos.copy(), self.data.xquat.copy()

    def site_pos(self, site: str) -> np.ndarray:
        """World position of a site at the last configuration passed to body_poses."""
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            raise KeyError(f"robot model has no site {site!r}")
        return self.data.site_xpos[sid].copy()


class RobotScene:
    """A robot in a viser scene (server-wide or one client's): meshes per body, posed per frame.

    ``scene`` is ``server.scene`` or ``client.scene``; ``atomic`` is the matching
    ``server.atomic`` / ``client.atomic`` so that a pose update reaches the browser as one batch.
    """

    def __init__(self, scene, atomic, model: mujoco.MjModel, name: str = "/robot",
                 color: tuple[int, int, int] | None = None, opacity: float | None = None,
                 geoms: list[GeomMesh] | None = None, shadows: bool | None = None) -> None:
        if shadows is None:
            shadows = os.environ.get("STUDIO_VIEWER_SHADOWS", "1") != "0"
        self.model = model
        self.name = name
        self._atomic = atomic
        self.kin = Kinematics(model)
        geoms = visual_geoms(model) if geoms is None else geoms
        self.bodies = sorted({g.body for g in geoms})
        self.frames = {}
        with atomic():
            self.root = scene.add_frame(name, show_axes=False)
            for b in self.bodies:
                bname = model.body(b).name or f"body{b}"
                self.frames[b] = scene.add_frame(f"{name}/{bname}", show_axes=False)
            for i, g in enumerate(geoms):
                rgb = tuple(int(c) for c in (g.rgba[:3] * 255)) if color is None else color
                alpha = opacity if opacity is not None else (
                    float(g.rgba[3]) if g.rgba[3] < 1 else None)
                bname = model.body(g.body).name or f"body{g.body}"
                scene.add_mesh_simple(
                    f"{name}/{bname}/g{i}", vertices=g.vertices, faces=g.faces, color=rgb,
                    opacity=alpha, position=g.pos, wxyz=g.quat, flat_shading=False,
                    cast_shadow=shadows, receive_shadow=shadows)
        self._index = np.asarray(self.bodies, dtype=np.int64)

    @property
    def visible(self) -> bool:
        return bool(self.root.visible)

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = value

    def set_body_poses(self, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """Move every body at once; arrays are indexed by MuJoCo body id."""
        pos, quat = xpos[self._index], xquat[self._index]
        with self._atomic():
            for k, b in enumerate(self.bodies):
                frame = self.frames[b]
                frame.position = pos[k]
                frame.wxyz = quat[k]

    def set_qpos(self, qpos: np.ndarray) -> None:
        self.set_body_poses(*self.kin.body_poses(qpos))

    def remove(self) -> None:
        self.root.remove()


class MotionPlayer:
    """Body poses of a reference motion for every frame, computed once with MuJoCo."""

    def __init__(self, model: mujoco.MjModel, root_pos: np.ndarray, root_quat: np.ndarray,
                 joint_pos: np.ndarray, joint_names: Sequence[str], fps: float = 30.0) -> None:
        self.fps = float(fps)
        kin = Kinematics(model)
        adr = kin.joint_adr(joint_names)
        T = int(joint_pos.shape[0])
        self.xpos = np.empty((T, model.nbody, 3))
        self.xquat = np.empty((T, model.nbody, 4))
        for t in range(T):
            q = kin.qpos(root_pos[t], root_quat[t], joint_pos[t], adr)
            self.xpos[t], self.xquat[t] = kin.body_poses(q)
        self.num_frames = T

    @classmethod
    def from_motion(cls, model: mujoco.MjModel, motion) -> MotionPlayer:
        return cls(model, motion.root_pos, motion.root_quat, motion.joint_pos,
                   motion.joint_names, fps=motion.fps)

    def show(self, robot: RobotScene, frame: int) -> None:
        t = int(np.clip(frame, 0, self.num_frames - 1))
        robot.set_body_poses(self.xpos[t], self.xquat[t])
