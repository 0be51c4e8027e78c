"""Polygon meshes of MJCF geoms, in their geom frames: the one geom-to-mesh converter.

This module owns the surface of a MuJoCo geom as a mesh (:func:`geom_mesh`): boxes exactly,
planes as one rectangle, spheres, ellipsoids, capsules and cylinders as surfaces of revolution
with a chosen resolution, mesh geoms as their triangles. It serves the projected camera image
(:class:`perception.camera.ProjectedRenderer`, coarse quads), the ground truth of the scan
(:mod:`perception.scoring`, fine triangles) and the page's scene (``webui.geoms``). No seed
equation: MuJoCo's geom conventions (boxes, spheres and ellipsoids centred on the frame origin,
capsules and cylinders along +z with half-length ``size[1]``, planes in the xy plane facing +z,
mesh vertices already in the geom frame). Imports ``mujoco`` and ``numpy`` only.

Faces are quads ``(F, 4)`` of vertex indices, counter-clockwise seen from outside; a triangle
repeats its last index, and the faces at a pole or a cap centre (a ring of radius 0, one vertex)
repeat the pole's index. :attr:`GeomMesh.triangles` splits them into triangles.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt

from perception.errors import ParameterError

__all__ = ["GeomMesh", "geom_mesh"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int_]


class GeomMesh(NamedTuple):
    """A geom's surface in its own frame: ``vertices`` (V, 3) m and ``quads`` (F, 4) vertex indices."""

    vertices: FloatArray
    quads: IntArray

    @property
    def triangles(self) -> IntArray:
        """(T, 3) triangles of the quads: ``(a, b, c), (a, c, d)``; a repeated index makes one triangle."""
        out: list[tuple[int, int, int]] = []
        for quad in self.quads.tolist():
            idx = [v for k, v in enumerate(quad) if v != quad[k - 1]]  # drop cyclically repeated indices
            if len(idx) == 3:
                out.append((idx[0], idx[1], idx[2]))
            elif len(idx) == 4:
                out.append((idx[0], idx[1], idx[2]))
                out.append((idx[0], idx[2], idx[3]))
        return np.asarray(out, dtype=np.int_).reshape(-1, 3)


def _lathe(profile: list[tuple[float, float]], n: int) -> tuple[FloatArray, IntArray]:
    """Vertices and quads of a surface of revolution about z: rings ``(r_k, z_k)`` bottom to top.

    Ring ``k`` has ``n`` vertices at azimuths ``2π j/n`` (one vertex where ``r = 0``); the quads
    between rings ``k`` and ``k + 1`` are counter-clockwise seen from outside.
    """
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ca, sa = np.cos(a), np.sin(a)
    verts: list[FloatArray] = []
    rings: list[IntArray] = []
    base = 0
    for r, z in profile:
        if r == 0.0:
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.full(n, base, dtype=np.int_))
            base += 1
        else:
            verts.append(np.column_stack((r * ca, r * sa, np.full(n, z))))
            rings.append(base + np.arange(n, dtype=np.int_))
            base += n
    quads = []
    for k in range(len(profile) - 1):
        lo, hi = rings[k].tolist(), rings[k + 1].tolist()
        for j in range(n):
            j1 = (j + 1) % n
            quads.append((lo[j], lo[j1], hi[j1], hi[j]))
    return np.concatenate(verts), np.asarray(quads, dtype=np.int_)


def geom_mesh(
    model: mujoco.MjModel, g: int, *, segments: int = 16, rings: int = 9, plane_half_m: float = 5.0
) -> GeomMesh | None:
    """The surface of geom ``g`` of ``model`` as a :class:`GeomMesh` in the geom frame (None: no surface).

    ``segments`` (≥ 3): vertices around the axis of spheres, ellipsoids, capsules and cylinders;
    ``rings`` (odd, ≥ 3): latitude rings of a sphere, poles and equator included (a capsule's
    equator is split into the two ends of its cylinder); ``plane_half_m`` (> 0, m): the half-extent
    drawn for an infinite plane (``size`` 0). Boxes, planes and mesh geoms are exact; heightfields
    and SDFs have no mesh here (None).
    """
    if not (isinstance(segments, int) and segments >= 3):
        raise ParameterError(f"segments must be an int >= 3, got {segments!r}")
    if not (isinstance(rings, int) and rings >= 3 and rings % 2 == 1):
        raise ParameterError(f"rings must be an odd int >= 3, got {rings!r}")
    if not (math.isfinite(plane_half_m) and plane_half_m > 0.0):
        raise ParameterError(f"plane_half_m must be finite and > 0 m, got {plane_half_m!r}")
    t = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], dtype=np.float64)
    G = mujoco.mjtGeom
    if t == G.mjGEOM_BOX:
        sx, sy, sz = size
        v = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)])
        f = np.array([[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]])
        return GeomMesh(v, f)
    if t == G.mjGEOM_PLANE:
        hx = float(size[0]) if size[0] > 0 else plane_half_m
        hy = float(size[1]) if size[1] > 0 else plane_half_m
        v = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        return GeomMesh(v, np.array([[0, 1, 2, 3]]))
    if t in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID, G.mjGEOM_CAPSULE):
        r = float(size[0])
        half = float(size[1]) if t == G.mjGEOM_CAPSULE else 0.0
        lats = np.linspace(-0.5 * math.pi, 0.5 * math.pi, rings)
        prof = [(r * math.cos(la), r * math.sin(la) + (half if la > 0 else -half)) for la in lats]
        if t == G.mjGEOM_CAPSULE:  # equator twice: the cylinder band
            m = rings // 2
            prof.insert(m + 1, (r, half))
            prof[m] = (r, -half)
        v, f = _lathe(prof, segments)
        if t == G.mjGEOM_ELLIPSOID:
            v = v * (size / r)
        return GeomMesh(v, f)
    if t == G.mjGEOM_CYLINDER:
        r, h = float(size[0]), float(size[1])
        v, f = _lathe([(0.0, -h), (r, -h), (r, h), (0.0, h)], segments)
        return GeomMesh(v, f)
    if t == G.mjGEOM_MESH:
        mid = int(model.geom_dataid[g])
        va, vn = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        fa, fn = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        v = np.asarray(model.mesh_vert[va : va + vn], dtype=np.float64)
        tri = np.asarray(model.mesh_face[fa : fa + fn], dtype=np.int_)
        return GeomMesh(v, np.column_stack((tri, tri[:, 2])))
    return None  # heightfields, SDFs: not in the cells
