"""Triangle meshes of the visible MJCF geoms of a cell, ready for viser.

Pure: reads a ``mujoco.MjModel`` and returns plain numpy data; no viser, no threads.
Every geom becomes one triangle mesh in its own geom frame (MuJoCo's conventions: boxes,
spheres and ellipsoids centred on the frame origin, capsules and cylinders along the frame's
+z axis, planes in the frame's xy plane facing +z, mesh vertices already expressed in the
geom frame by the compiler). The page places each mesh at the world pose of its geom,
``Snapshot.geom_xpos[g]`` (m) and ``Snapshot.geom_wxyz[g]`` (unit quaternion w, x, y, z).

Skipped: geoms with ``rgba`` alpha 0, geoms in group >= 3 (MuJoCo's convention for collision
and helper geoms hidden by default), and types that have no surface here (height fields, SDFs).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from perception.geom_mesh import geom_mesh

__all__ = ["GeomDrawing", "drawings", "HIDDEN_GROUP_MIN", "PLANE_DEFAULT_HALF_M"]

HIDDEN_GROUP_MIN = 3  # geoms in this group or above are not drawn
PLANE_DEFAULT_HALF_M = 5.0  # half-extent drawn for an infinite plane (size 0), m
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0])  # MuJoCo's default geom rgba


@dataclass(frozen=True)
class GeomDrawing:
    """One geom as a triangle mesh in its geom frame.

    ``vertices`` (V, 3) float32 m, ``faces`` (F, 3) uint32, ``color`` RGB 0..255,
    ``opacity`` in (0, 1] (None when opaque). ``static`` geoms are welded to the world body and
    never move, so the page places them once.
    """

    geom_id: int
    node_name: str
    kind: str  # "plane" | "box" | "sphere" | "capsule" | "ellipsoid" | "cylinder" | "mesh"
    vertices: NDArray[np.float32]
    faces: NDArray[np.uint32]
    color: tuple[int, int, int]
    opacity: float | None
    static: bool
    flat_shading: bool


_KIND = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
}


def _geom_rgba(model: mujoco.MjModel, g: int) -> NDArray[np.float64]:
    """The displayed colour of geom ``g``: its rgba, or its material's (times the mean texel of
    the material's RGB texture) when the geom keeps MuJoCo's default rgba."""
    rgba = np.array(model.geom_rgba[g], dtype=np.float64)
    mat = int(model.geom_matid[g])
    if mat < 0 or not np.allclose(rgba, _DEFAULT_RGBA):
        return rgba
    rgba = np.array(model.mat_rgba[mat], dtype=np.float64)
    texid = model.mat_texid[mat]
    tex = int(np.max(texid)) if np.ndim(texid) else int(texid)
    if tex >= 0 and int(model.tex_nchannel[tex]) >= 3:
        adr = int(model.tex_adr[tex])
        n = int(model.tex_width[tex]) * int(model.tex_height[tex]) * int(model.tex_nchannel[tex])
        texels = np.asarray(model.tex_data[adr : adr + n], dtype=np.float64)
        texels = texels.reshape(-1, int(model.tex_nchannel[tex]))[:, :3]
        rgba[:3] *= texels.mean(axis=0) / 255.0
    return rgba


def _mesh_of(model: mujoco.MjModel, g: int) -> tuple[NDArray, NDArray]:
    mesh = geom_mesh(model, g, segments=32, rings=17, plane_half_m=PLANE_DEFAULT_HALF_M)
    assert mesh is not None, g  # every kind in _KIND has a mesh
    return mesh.vertices, mesh.triangles


def _is_static(model: mujoco.MjModel, g: int) -> bool:
    body = int(model.geom_bodyid[g])
    return int(model.body_weldid[body]) == 0 and int(model.body_mocapid[body]) < 0


def drawings(model: mujoco.MjModel, *, root: str = "/cell") -> list[GeomDrawing]:
    """The visible geoms of ``model`` as meshes, in geom-id order (see the module docstring)."""
    out: list[GeomDrawing] = []
    for g in range(model.ngeom):
        kind = _KIND.get(int(model.geom_type[g]))
        if kind is None or int(model.geom_group[g]) >= HIDDEN_GROUP_MIN:
            continue
        rgba = _geom_rgba(model, g)
        if rgba[3] <= 0.0:
            continue
        vertices, faces = _mesh_of(model, g)
        name = model.geom(g).name or f"{model.body(int(model.geom_bodyid[g])).name}_{kind}"
        safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name)
        out.append(
            GeomDrawing(
                geom_id=g,
                node_name=f"{root}/g{g:03d}_{safe}",
                kind=kind,
                vertices=np.ascontiguousarray(vertices, dtype=np.float32),
                faces=np.ascontiguousarray(faces, dtype=np.uint32),
                color=tuple(int(round(c * 255)) for c in np.clip(rgba[:3], 0.0, 1.0)),  # type: ignore[arg-type]
                opacity=None if rgba[3] >= 1.0 else float(rgba[3]),
                static=_is_static(model, g),
                flat_shading=kind in ("box", "plane", "mesh"),
            )
        )
    return out
