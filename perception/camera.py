"""The image of a scene camera (arm 2's by default) for the page, by MuJoCo or by a numpy rasteriser.

This module owns rendering a camera: :class:`CameraImageSource` renders ``a2_camera`` (or any
scene camera) for the page, with backends tried in this order by ``backend="auto"``:
``"mujoco-egl"`` (MuJoCo's offscreen renderer in a headless EGL context; with Mesa llvmpipe on
this 2-core machine about 10 ms per 320×240 frame and 4 ms per 160×120 frame without shadows,
70-100 ms with them: ``bench/bench_camera.py``), ``"mujoco-osmesa"`` (needs ``libosmesa6``, not
installed by default), then ``"projected"``: :class:`ProjectedRenderer`, a numpy z-buffer
rasteriser of the scene's geoms (the meshes of :mod:`perception.geom_mesh`: boxes, capsules,
cylinders, spheres, ellipsoids, meshes; textured planes) drawn flat-shaded with the pinhole model
of :mod:`control.camera_model` (about 20 ms per 320×240 frame; its geom-id image matches
MuJoCo's segmentation on more than 99 % of the pixels). The EGL context is made directly
(``mujoco.egl.GLContext``), so it works whatever ``MUJOCO_GL`` was when ``mujoco`` was first
imported (``mujoco.Renderer`` would need ``MUJOCO_GL=egl`` set before that import); importing
``mujoco.egl`` sets ``PYOPENGL_PLATFORM=egl`` if it is unset. Seed 000
(``shared/seeds/000_80c938c3b46de820.txt``) §III-E: the operator watches the scene through the
camera arm's camera; its 30 Hz pose tracker is :mod:`perception.tracker`, the camera's
intrinsics and poses :mod:`perception.cameras`.

Camera frame C: OpenCV (z forward, x right, y down), :mod:`perception.cameras`.

Imports: ``control``, ``scenes`` and ``perception`` only (never ``server`` or ``webui``).
"""

from __future__ import annotations

import contextlib
import math
import threading
from typing import Any, Literal

import mujoco
import numpy as np
import numpy.typing as npt

from perception.cameras import CAMERA, camera_id, camera_intrinsics, camera_pose
from perception.errors import ParameterError, RenderError
from perception.geom_mesh import geom_mesh
from scenes import Scene

__all__ = ["BACKENDS", "Backend", "CameraImageSource", "ProjectedRenderer"]

FloatArray = npt.NDArray[np.float64]
Backend = Literal["auto", "mujoco-egl", "mujoco-osmesa", "projected"]
BACKENDS: tuple[str, ...] = ("auto", "mujoco-egl", "mujoco-osmesa", "projected")


# -- rendering ---------------------------------------------------------------------------------


def _make_gl_context(kind: str, width: int, height: int) -> Any:
    """An offscreen OpenGL context for MuJoCo (``kind``: ``"egl"`` or ``"osmesa"``)."""
    if kind == "egl":
        from mujoco.egl import GLContext
    elif kind == "osmesa":
        from mujoco.osmesa import GLContext  # type: ignore[no-redef]
    else:  # pragma: no cover - internal
        raise ParameterError(f"GL context kind must be 'egl' or 'osmesa', got {kind!r}")
    return GLContext(width, height)


class _MujocoBackend:
    """MuJoCo's offscreen renderer (``mujoco.Renderer``'s steps, with our own GL context)."""

    def __init__(self, model: mujoco.MjModel, camera_id: int, width: int, height: int, kind: str, shadows: bool):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ParameterError(
                f"{width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight} (<visual><global offwidth/offheight>)"
            )
        self._ctx = _make_gl_context(kind, width, height)
        self._model = model
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = camera_id
        self._opt = mujoco.MjvOption()
        with self._ctx.as_current():
            self._scn = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
            self._con: mujoco.MjrContext | None = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = shadows
        self._scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    def render(self, data: mujoco.MjData) -> npt.NDArray[np.uint8]:
        if self._con is None:
            raise RenderError("render called after close()")
        with self._ctx.as_current():
            mujoco.mjv_updateScene(self._model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scn)
            mujoco.mjr_render(self._rect, self._scn, self._con)
            mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return np.ascontiguousarray(self._rgb[::-1])

    def render_segmentation(self, data: mujoco.MjData) -> npt.NDArray[np.int32]:
        """Geom ids (H, W), −1 where no geom (MuJoCo's segmentation rendering)."""
        if self._con is None:
            raise RenderError("render called after close()")
        flags = self._scn.flags.copy()
        try:
            self._scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            self._scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            with self._ctx.as_current():
                mujoco.mjv_updateScene(
                    self._model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scn
                )
                mujoco.mjr_render(self._rect, self._scn, self._con)
                mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        finally:
            np.copyto(self._scn.flags, flags)
        rgb = self._rgb[::-1].astype(np.int64)
        seg = rgb[:, :, 0] + (rgb[:, :, 1] << 8) + (rgb[:, :, 2] << 16)  # segid + 1, 0: background
        n = self._scn.ngeom
        lut = np.full(n + 2, -1, dtype=np.int32)
        for i in range(n):
            vg = self._scn.geoms[i]
            if vg.segid >= 0 and vg.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lut[vg.segid + 1] = vg.objid
        out: npt.NDArray[np.int32] = lut[np.clip(seg, 0, n + 1)]
        return out

    def close(self) -> None:
        if self._con is not None:
            with self._ctx.as_current():
                self._con.free()
            self._con = None
            self._ctx.free()


class CameraImageSource:
    """The image of a scene camera (default ``a2_camera``) at ``width``×``height`` px, RGB uint8.

    ``backend="auto"`` tries ``"mujoco-egl"``, then ``"mujoco-osmesa"``, then falls back to
    ``"projected"`` (module docstring); the chosen one is in :attr:`backend` and the reasons the
    others failed in :attr:`fallback_reason`. A GL backend renders one frame on construction
    (the first frame compiles shaders: 0.2-0.8 s with llvmpipe). ``shadows`` (GL only) costs
    60-90 ms a frame with llvmpipe (the 2048² shadow map of the cell), so it is off by default
    (it also turns MuJoCo's reflections on).

    :meth:`render` reads ``data`` (call it where nothing steps that ``data``);
    :meth:`render_qpos` renders from a copy of ``qpos`` on a private ``MjData`` and may run in
    another thread than the physics. Calls are serialised by a lock.
    """

    def __init__(
        self,
        scene: Scene,
        width: int = 320,
        height: int = 240,
        *,
        camera: str = CAMERA,
        backend: Backend = "auto",
        shadows: bool = False,
    ) -> None:
        if backend not in BACKENDS:
            raise ParameterError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
            raise ParameterError(f"width and height must be positive ints (px), got {width!r}x{height!r}")
        self.scene = scene
        self.width, self.height = width, height
        self.camera_id = camera_id(scene, camera)
        self.intrinsics = camera_intrinsics(scene, width, height, camera)
        self._lock = threading.Lock()
        self._data = mujoco.MjData(scene.mj_model)
        mujoco.mj_resetDataKeyframe(scene.mj_model, self._data, scene.home_key_id)
        mujoco.mj_forward(scene.mj_model, self._data)
        reasons: list[str] = []
        self._gl: _MujocoBackend | None = None
        self._projected: ProjectedRenderer | None = None
        self.backend: str = "projected"
        order = ("mujoco-egl", "mujoco-osmesa", "projected") if backend == "auto" else (backend,)
        for name in order:
            if name == "projected":
                self._projected = ProjectedRenderer(scene, width, height, camera=camera)
                break
            gl: _MujocoBackend | None = None
            try:
                gl = _MujocoBackend(scene.mj_model, self.camera_id, width, height, name.split("-")[1], shadows)
                gl.render(self._data)  # fails here if the context cannot draw
            except Exception as exc:  # no GL: fall back (auto) or report (explicit backend)
                if gl is not None:
                    with contextlib.suppress(Exception):
                        gl.close()
                if backend != "auto":
                    raise RenderError(f"camera backend {name!r} is unavailable: {exc}") from exc
                reasons.append(f"{name}: {type(exc).__name__}: {exc}")
                continue
            self._gl = gl
            self.backend = name
            break
        self.fallback_reason: str | None = "; ".join(reasons) or None

    def render(self, data: mujoco.MjData) -> npt.NDArray[np.uint8]:
        """The image (H, W, 3) uint8, row 0 at the top, of the camera at the state ``data``."""
        with self._lock:
            if self._gl is not None:
                return self._gl.render(data)
            assert self._projected is not None
            return self._projected.render(data)

    def render_segmentation(self, data: mujoco.MjData) -> npt.NDArray[np.int32]:
        """Geom ids (H, W) int32 seen by each pixel, −1 where none (both backends)."""
        with self._lock:
            if self._gl is not None:
                return self._gl.render_segmentation(data)
            assert self._projected is not None
            return self._projected.render_with_ids(data)[1]

    def render_qpos(self, qpos: npt.ArrayLike) -> npt.NDArray[np.uint8]:
        """The image at the configuration ``qpos`` (nq,) (kinematics on a private ``MjData``)."""
        q = np.asarray(qpos, dtype=np.float64)
        if q.shape != (self.scene.mj_model.nq,):
            raise ParameterError(f"qpos must have shape ({self.scene.mj_model.nq},), got {q.shape}")
        with self._lock:
            m, d = self.scene.mj_model, self._data
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_camlight(m, d)
            if self._gl is not None:
                return self._gl.render(d)
            assert self._projected is not None
            return self._projected.render(d)

    def close(self) -> None:
        """Free the GL context (if any); rendering afterwards raises :class:`~perception.errors.RenderError`."""
        with self._lock:
            if self._gl is not None:
                self._gl.close()

    def __enter__(self) -> CameraImageSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- the projected fallback ------------------------------------------------------------------


def _clip_near(poly: FloatArray, near: float) -> FloatArray:
    """Sutherland-Hodgman clip of a polygon (K, 3) in C against the plane ``Z = near``."""
    out = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.asarray(out)


class ProjectedRenderer:
    """Flat-shaded numpy rasteriser of a scene's geoms seen by a camera (no OpenGL).

    Every drawable geom (MuJoCo visual groups 0-2, alpha > 0) is a convex mesh of planar quads
    (boxes exactly; spheres, capsules, ellipsoids, cylinders tessellated; mesh geoms as
    triangles); back faces are culled, faces crossing the near plane clipped, and each face
    filled with a z-buffer on ``1/Z``, which is affine in the pixel coordinates on a plane:
    ``1/Z = n_c · ((u − c_x)/f_x, (v − c_y)/f_y, 1) / (n_c · p_c)``. Planes (the floor) are
    ray-cast per pixel, with their 2-D texture sampled. Shading: MuJoCo's headlight
    (ambient 0.1, diffuse 0.4) plus each light as a directional one, Lambert.
    """

    def __init__(self, scene: Scene, width: int, height: int, *, camera: str = CAMERA) -> None:
        m = scene.mj_model
        self.scene = scene
        self.camera = camera
        self.K = camera_intrinsics(scene, width, height, camera)
        self.width, self.height = width, height
        self.near_m = float(m.vis.map.znear * m.stat.extent)
        drawable = [
            g
            for g in range(m.ngeom)
            if int(m.geom_group[g]) < 3
            and float(self._rgba(m, g)[3]) > 0.0
            and m.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE
        ]
        verts, quads, fgeom, convex = [], [], [], []
        base = 0
        self._geom_of_vertex: list[int] = []
        for g in drawable:
            # tessellation of the round shapes: 12 around (16 for cylinders), 7 latitude rings
            segments = 16 if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER else 12
            mesh = geom_mesh(m, g, segments=segments, rings=7)
            if mesh is None:
                continue
            v, f = mesh
            verts.append(v)
            quads.append(f + base)
            fgeom.extend([g] * len(f))
            convex.extend([m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH] * len(f))
            self._geom_of_vertex.extend([g] * len(v))
            base += len(v)
        self._v_local = np.concatenate(verts) if verts else np.zeros((0, 3))
        self._quads = np.concatenate(quads) if quads else np.zeros((0, 4), dtype=np.int_)
        self._vgeom = np.asarray(self._geom_of_vertex, dtype=np.int_)
        self._fgeom = np.asarray(fgeom, dtype=np.int_)
        self._convex = np.asarray(convex, dtype=bool)
        self._rgb = np.asarray([self._rgba(m, g)[:3] for g in range(m.ngeom)], dtype=np.float64)
        self._planes = [
            g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and int(m.geom_group[g]) < 3
        ]
        self._textures = {g: self._plane_texture(m, g) for g in self._planes}
        # pixel rays (integer pixel centres) in C, z = 1
        ray_x = (np.arange(width) - self.K.cx_px) / self.K.fx_px
        ray_y = (np.arange(height) - self.K.cy_px) / self.K.fy_px
        self._rays = np.stack(np.broadcast_arrays(ray_x[None, :], ray_y[:, None], np.ones((height, width))), axis=-1)
        self.background = np.array([0.0, 0.0, 0.0])

    @staticmethod
    def _rgba(m: mujoco.MjModel, g: int) -> FloatArray:
        mat = int(m.geom_matid[g])
        return np.asarray(m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g], dtype=np.float64)

    @staticmethod
    def _plane_texture(m: mujoco.MjModel, g: int) -> tuple[npt.NDArray[np.uint8], FloatArray] | None:
        mat = int(m.geom_matid[g])
        if mat < 0:
            return None
        try:
            tex = int(m.mat_texid[mat][int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
        except (AttributeError, IndexError, TypeError):  # older layouts
            return None
        if tex < 0 or int(m.tex_type[tex]) != int(mujoco.mjtTexture.mjTEXTURE_2D):
            return None
        w, h, c = int(m.tex_width[tex]), int(m.tex_height[tex]), int(m.tex_nchannel[tex])
        adr = int(m.tex_adr[tex])
        img = np.asarray(m.tex_data[adr : adr + w * h * c], dtype=np.uint8).reshape(h, w, c)[:, :, :3]
        return img, np.asarray(m.mat_texrepeat[mat], dtype=np.float64)

    def _shade(self, normals_w: FloatArray, view_w: FloatArray, data: mujoco.MjData) -> FloatArray:
        """Lambert intensity (F,) of unit normals under the headlight and the model's lights."""
        m = self.scene.mj_model
        inten = np.full(len(normals_w), float(np.mean(m.vis.headlight.ambient)))
        inten += float(np.mean(m.vis.headlight.diffuse)) * np.maximum(0.0, -(normals_w @ view_w))
        for i in range(m.nlight):
            if not m.light_active[i]:
                continue
            d = np.asarray(data.light_xdir[i], dtype=np.float64)
            inten += float(np.mean(m.light_diffuse[i])) * np.maximum(0.0, -(normals_w @ d))
            inten += float(np.mean(m.light_ambient[i]))
        return np.clip(inten, 0.0, 1.0)

    def render(self, data: mujoco.MjData) -> npt.NDArray[np.uint8]:
        """The image (H, W, 3) uint8 of the camera at the state ``data`` (kinematics computed)."""
        return self.render_with_ids(data)[0]

    def render_with_ids(self, data: mujoco.MjData) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int32]]:
        """The image (H, W, 3) uint8 and the geom id (H, W) int32 of each pixel (−1: none)."""
        H, W = self.height, self.width
        T_wc = camera_pose(self.scene, data, self.camera)
        R_wc, t_wc = T_wc[:3, :3], T_wc[:3, 3]
        img = np.empty((H, W, 3))
        img[:] = self.background
        inv_z = np.zeros((H, W))  # 1/Z of the nearest surface so far (0: nothing)
        ids = np.full((H, W), -1, dtype=np.int32)
        self._draw_planes(data, R_wc, t_wc, img, inv_z, ids)
        if len(self._quads):
            self._draw_faces(data, R_wc, t_wc, img, inv_z, ids)
        out: npt.NDArray[np.uint8] = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return out, ids

    def _draw_planes(
        self,
        data: mujoco.MjData,
        R_wc: FloatArray,
        t_wc: FloatArray,
        img: FloatArray,
        inv_z: FloatArray,
        ids: npt.NDArray[np.int32],
    ) -> None:
        m = self.scene.mj_model
        rays_w = self._rays @ R_wc.T  # (H, W, 3), C's z component = 1 so t is the depth Z
        for g in self._planes:
            Rg = np.asarray(data.geom_xmat[g], dtype=np.float64).reshape(3, 3)
            pg = np.asarray(data.geom_xpos[g], dtype=np.float64)
            n = Rg[:, 2]
            denom = rays_w @ n
            num = float(n @ (pg - t_wc))
            if num >= 0.0:  # the camera is below the plane: its back face
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                Z = num / denom
            hit = (Z > self.near_m) & np.isfinite(Z)
            p = t_wc + rays_w * np.where(hit, Z, 0.0)[..., None] - pg
            lx, ly = p @ Rg[:, 0], p @ Rg[:, 1]
            sx, sy = float(m.geom_size[g][0]), float(m.geom_size[g][1])
            if sx > 0.0:
                hit &= np.abs(lx) <= sx
            if sy > 0.0:
                hit &= np.abs(ly) <= sy
            with np.errstate(divide="ignore"):
                iz = np.where(hit, 1.0 / np.where(hit, Z, 1.0), 0.0)
            hit &= iz > inv_z
            if not hit.any():
                continue
            shade = float(self._shade(n[None, :], R_wc[:, 2], data)[0])
            colour = np.broadcast_to(self._rgb[g], img.shape)
            tex = self._textures.get(g)
            if tex is not None:
                timg, rep = tex
                th, tw = timg.shape[:2]
                su = ((lx / (2.0 * sx) + 0.5) * rep[0]) % 1.0 if sx > 0 else (lx * rep[0]) % 1.0
                sv = ((ly / (2.0 * sy) + 0.5) * rep[1]) % 1.0 if sy > 0 else (ly * rep[1]) % 1.0
                ti = np.clip((sv * th).astype(np.int_), 0, th - 1)
                tj = np.clip((su * tw).astype(np.int_), 0, tw - 1)
                colour = colour * (timg[ti, tj] / 255.0)
            img[hit] = colour[hit] * shade
            inv_z[hit] = iz[hit]
            ids[hit] = g

    def _draw_faces(
        self,
        data: mujoco.MjData,
        R_wc: FloatArray,
        t_wc: FloatArray,
        img: FloatArray,
        inv_z: FloatArray,
        ids: npt.NDArray[np.int32],
    ) -> None:
        K, near = self.K, self.near_m
        gx = np.asarray(data.geom_xmat, dtype=np.float64).reshape(-1, 3, 3)
        gp = np.asarray(data.geom_xpos, dtype=np.float64)
        vg = self._vgeom
        vw = np.einsum("vij,vj->vi", gx[vg], self._v_local) + gp[vg]  # (V, 3) world
        vc = (vw - t_wc) @ R_wc  # (V, 3) camera
        Q = self._quads
        fw = vw[Q]  # (F, 4, 3)
        n = np.cross(fw[:, 2] - fw[:, 0], fw[:, 3] - fw[:, 1])
        nn = np.linalg.norm(n, axis=1)
        ok = nn > 1e-12
        n = n / np.where(ok, nn, 1.0)[:, None]
        centre = fw.mean(axis=1)
        outward = np.einsum("fi,fi->f", n, centre - gp[self._fgeom])
        flip = self._convex & (outward < 0.0)
        n[flip] = -n[flip]
        facing = np.einsum("fi,fi->f", n, t_wc - fw[:, 0]) > 0.0
        fc = vc[Q]  # (F, 4, 3)
        zmax = fc[:, :, 2].max(axis=1)
        keep = ok & facing & (zmax > near)
        if not keep.any():
            return
        idx = np.nonzero(keep)[0]
        shade = self._shade(n[idx], R_wc[:, 2], data)
        fgeom = self._fgeom[idx]
        colours = self._rgb[fgeom] * shade[:, None]
        n_c = n[idx] @ R_wc  # normals in C
        d_c = np.einsum("fi,fi->f", n_c, fc[idx, 0])  # plane n_c · p = d_c
        zmin = fc[idx, :, 2].min(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = np.maximum(fc[idx, :, 2], near)
            uv = np.stack((K.cx_px + K.fx_px * fc[idx, :, 0] / zs, K.cy_px + K.fy_px * fc[idx, :, 1] / zs), axis=-1)
        H, W = self.height, self.width
        for j, f in enumerate(idx.tolist()):
            if abs(d_c[j]) < 1e-12:
                continue
            if zmin[j] < near:
                poly_c = _clip_near(fc[f], near)
                if len(poly_c) < 3:
                    continue
                pts = np.column_stack(
                    (K.cx_px + K.fx_px * poly_c[:, 0] / poly_c[:, 2], K.cy_px + K.fy_px * poly_c[:, 1] / poly_c[:, 2])
                )
            else:
                pts = uv[j]
            x0 = max(int(math.ceil(float(pts[:, 0].min()))), 0)
            x1 = min(int(math.floor(float(pts[:, 0].max()))), W - 1)
            y0 = max(int(math.ceil(float(pts[:, 1].min()))), 0)
            y1 = min(int(math.floor(float(pts[:, 1].max()))), H - 1)
            if x0 > x1 or y0 > y1:
                continue
            xs = np.arange(x0, x1 + 1, dtype=np.float64)[None, :]
            ys = np.arange(y0, y1 + 1, dtype=np.float64)[:, None]
            area = 0.0
            k = len(pts)
            for i in range(k):
                a, b = pts[i], pts[(i + 1) % k]
                area += a[0] * b[1] - b[0] * a[1]
            sgn = 1.0 if area >= 0.0 else -1.0
            inside = np.ones((y1 - y0 + 1, x1 - x0 + 1), dtype=bool)
            for i in range(k):
                a, b = pts[i], pts[(i + 1) % k]
                ex, ey = float(b[0] - a[0]), float(b[1] - a[1])
                if ex == 0.0 and ey == 0.0:
                    continue
                inside &= sgn * (ex * (ys - float(a[1])) - ey * (xs - float(a[0]))) >= 0.0
            if not inside.any():
                continue
            ncx, ncy, ncz = n_c[j]
            iz = (ncx * (xs - K.cx_px) / K.fx_px + ncy * (ys - K.cy_px) / K.fy_px + ncz) / d_c[j]
            region = inv_z[y0 : y1 + 1, x0 : x1 + 1]
            win = inside & (iz > region)
            region[win] = np.broadcast_to(iz, win.shape)[win]
            img[y0 : y1 + 1, x0 : x1 + 1][win] = colours[j]
            ids[y0 : y1 + 1, x0 : x1 + 1][win] = fgeom[j]
