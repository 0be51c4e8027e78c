"""The monocular camera of arm 2: its image for the page and its 30 Hz pose tracker.

Seed 000 (``shared/seeds/000_80c938c3b46de820.txt``) §III-E: "the goal of the vision system is
to retrieve the object and gripper poses required by the shared control framework"; §IV: "the
poses of the gripper and of the target object in the camera frame were reconstructed by
feeding the model-based ViSP tracker with the segmented location of some fiducial markers
acquired at 30 Hz". Here:

- :class:`CameraImageSource` renders ``a2_camera`` for the page. Backends, tried in this order
  by ``backend="auto"``: ``"mujoco-egl"`` (MuJoCo's offscreen renderer in a headless EGL
  context; with Mesa llvmpipe on this 2-core machine about 10 ms per 320×240 frame and 4 ms
  per 160×120 frame without shadows, 70-100 ms with them: ``bench/bench_camera.py``),
  ``"mujoco-osmesa"`` (needs ``libosmesa6``, not installed by default), then ``"projected"``:
  a numpy z-buffer rasteriser of the scene's geoms (boxes, capsules, cylinders, spheres,
  ellipsoids, meshes, textured planes) drawn flat-shaded with the same pinhole model as
  :mod:`control.ibvs` (about 20 ms per 320×240 frame; its geom-id image matches MuJoCo's
  segmentation on more than 99 % of the pixels). The EGL context is made directly
  (``mujoco.egl.GLContext``), so it works whatever ``MUJOCO_GL`` was when ``mujoco`` was first
  imported (``mujoco.Renderer`` would need ``MUJOCO_GL=egl`` set before that import);
  importing ``mujoco.egl`` sets ``PYOPENGL_PLATFORM=egl`` if it is unset.
- :class:`Tracker` turns the true poses of the gripper TCP and of the objects into the
  camera's *estimates*: refreshed at 30 Hz and held in between, with pixel noise, depth noise
  growing with distance and a little orientation noise, lost when out of the image or occluded.

Camera frame C: OpenCV (z forward, x right, y down), see :mod:`control.ibvs`; MuJoCo's camera
frame looks along −z with y up, so ``R_wc = cam_xmat · diag(1, −1, −1)``.

Imports: ``control`` and ``scenes`` only (never ``server`` or ``webui``).
"""

from __future__ import annotations

import contextlib
import math
import threading
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from control.camera_model import CameraIntrinsics
from control.rotations import exp_so3, matrix_to_quat, quat_to_matrix
from perception.errors import ParameterError, RenderError, UnknownNameError
from perception.geom_mesh import geom_mesh
from scenes import Scene

__all__ = [
    "BACKENDS",
    "CameraImageSource",
    "PoseEstimate",
    "ProjectedRenderer",
    "Tracker",
    "TrackerParams",
    "camera_intrinsics",
    "camera_pose",
    "ibvs_points_w",
    "tcp_to_camera",
]

FloatArray = npt.NDArray[np.float64]
Backend = Literal["auto", "mujoco-egl", "mujoco-osmesa", "projected"]
BACKENDS: tuple[str, ...] = ("auto", "mujoco-egl", "mujoco-osmesa", "projected")
CAMERA = "a2_camera"
#: MuJoCo camera axes (x right, y up, looking along −z) to OpenCV (x right, y down, z forward).
MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


# -- camera model ------------------------------------------------------------------------------


def _camera_id(scene: Scene, camera: str) -> int:
    if camera not in scene.cameras:
        raise UnknownNameError(f"unknown camera {camera!r}; cameras: {sorted(scene.cameras)}")
    return scene.cameras[camera]


def camera_pose(scene: Scene, data: mujoco.MjData, camera: str = CAMERA) -> FloatArray:
    """``T_wc`` (4, 4) world-from-camera of a MuJoCo camera in the OpenCV convention.

    ``R_wc = cam_xmat · diag(1, −1, −1)``, ``t_wc = cam_xpos`` (m); needs ``mj_kinematics`` (or
    ``mj_forward``) to have run on ``data``.
    """
    cid = _camera_id(scene, camera)
    T = np.eye(4)
    T[:3, :3] = np.asarray(data.cam_xmat[cid], dtype=np.float64).reshape(3, 3) @ MJ_TO_CV
    T[:3, 3] = data.cam_xpos[cid]
    return T


def camera_intrinsics(scene: Scene, width: int, height: int, camera: str = CAMERA) -> CameraIntrinsics:
    """Pinhole intrinsics of a MuJoCo camera rendered at ``width``×``height`` px (``cam_fovy``)."""
    cid = _camera_id(scene, camera)
    fovy = math.radians(float(scene.mj_model.cam_fovy[cid]))
    return CameraIntrinsics.from_fovy(fovy_rad=fovy, width_px=int(width), height_px=int(height))


def tcp_to_camera(scene: Scene, camera: str = CAMERA) -> FloatArray:
    """The constant ``T_fc`` (4, 4): camera frame C (OpenCV) in arm 2's Pinocchio TCP frame F.

    Computed at the home keyframe as ``T_wf⁻¹ T_wc`` with ``T_wf`` from Pinocchio's FK of
    ``scene.camera_arm`` and ``T_wc`` from MuJoCo (:func:`camera_pose`). For ``a2_camera`` it is
    the identity to 1e-9 (the camera sits on ``a2_tcp`` with axes x, −y, −z of the site).
    """
    arm = scene.camera_arm
    data = scene.make_data()
    pdata = arm.model.createData()
    pin.framesForwardKinematics(arm.model, pdata, np.asarray(data.qpos[arm.qpos_adr], dtype=np.float64))
    T_wf = pdata.oMf[arm.tcp_frame_id].homogeneous
    out: FloatArray = np.linalg.solve(T_wf, camera_pose(scene, data, camera))
    return out


# -- rendering ---------------------------------------------------------------------------------


def _make_gl_context(kind: str, width: int, height: int) -> Any:
    """An offscreen OpenGL context for MuJoCo (``kind``: ``"egl"`` or ``"osmesa"``)."""
    if kind == "egl":
        from mujoco.egl import GLContext
    elif kind == "osmesa":
        from mujoco.osmesa import GLContext  # type: ignore[no-redef]
    else:  # pragma: no cover - internal
        raise ValueError(kind)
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
        self.camera_id = _camera_id(scene, camera)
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


# -- the tracker -------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackerParams:
    """Noise and rate of the simulated pose tracker (seed 000 §IV: fiducials at 30 Hz).

    - ``rate_hz`` (> 0): refresh rate; estimates are held in between.
    - ``pixel_noise_px`` (≥ 0): σ of the image position of a target, per axis.
    - ``depth_noise_m``, ``depth_noise_per_m`` (≥ 0): σ_Z = a + b Z² (m) — the error of a depth
      read from the apparent size of a target grows with the square of its distance.
    - ``rotation_noise_rad`` (≥ 0): σ of each component of the orientation error (rotation
      vector, in the target frame).
    - ``border_px`` (≥ 0): a target whose image position is within this of the border is lost.
    - ``occlusion``: lose a target when the ray from the camera to its centre first hits
      another geom.
    - ``dropout_probability`` ∈ [0, 1): chance that a visible target is missed at a refresh.
    - ``width_px``, ``height_px``: the tracker's image size (pixel noise is in these pixels).
    """

    rate_hz: float = 30.0
    pixel_noise_px: float = 0.7
    depth_noise_m: float = 0.002
    depth_noise_per_m: float = 0.005
    rotation_noise_rad: float = math.radians(0.5)
    border_px: float = 0.0
    occlusion: bool = True
    dropout_probability: float = 0.0
    width_px: int = 320
    height_px: int = 240

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0.0):
            raise ParameterError(f"rate_hz must be finite and in (0, inf) Hz, got {self.rate_hz!r}")
        for name in ("pixel_noise_px", "depth_noise_m", "depth_noise_per_m", "rotation_noise_rad", "border_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be finite and in [0, inf), got {v!r}")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ParameterError(f"dropout_probability must be in [0, 1), got {self.dropout_probability!r}")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ParameterError(f"{name} must be a positive int, got {v!r}")


class PoseEstimate(NamedTuple):
    """The tracker's estimate of one target, in W.

    ``p_w`` (3,) m and ``quat_wxyz`` (4,) of the target frame (the gripper TCP site, or an
    object's body frame), NaN until the target has been seen once; ``visible``: seen at the last
    refresh (else the pose is held from ``t_meas_s``); ``t_meas_s``: time of the measurement
    (−inf if never seen); ``xy``: (2,) normalised image position of the target's centre at the
    last refresh (NaN when out of view).
    """

    p_w: FloatArray
    quat_wxyz: FloatArray
    visible: bool
    t_meas_s: float
    xy: FloatArray


class TrackerState(NamedTuple):
    """A :class:`Tracker`'s mutable state: its noise generator, sample clock and held estimates."""

    rng: dict[str, Any]
    k: int
    next_t: float
    last_refresh_s: float
    estimates: dict[str, PoseEstimate]


_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)


class Tracker:
    """Camera estimates of the gripper TCP and of the objects, refreshed at ``rate_hz``.

    ``update(t, data)`` refreshes when ``t`` has reached the next sample time ``k / rate_hz``
    and returns the held estimates otherwise (keys ``"gripper"`` and the object names). At a
    refresh, for each target with centre ``p_c = (X, Y, Z)`` in C:

    - lost if ``Z`` ≤ the near plane, its pixel ``(u, v)`` is outside the image shrunk by
      ``border_px``, it is occluded (``mj_ray`` from the camera), or a random dropout;
    - else ``x̂ = X/Z + n_x``, ``ŷ = Y/Z + n_y`` with ``σ = pixel_noise_px / f``,
      ``Ẑ = Z + n_Z`` with ``σ_Z = a + b Z²``, ``p̂_c = Ẑ (x̂, ŷ, 1)``,
      ``R̂ = R exp([n_θ]×)``; the frame origin moves with the centre (the estimate is the
      true pose shifted by ``p̂_c − p_c`` rotated into W). The camera pose is known exactly
      (arm 2's kinematics).

    Seeded: the same seed and the same calls give the same estimates.
    """

    def __init__(self, scene: Scene, params: TrackerParams | None = None, *, seed: int = 0, camera: str = CAMERA):
        self.scene = scene
        self.params = params or TrackerParams()
        self.camera = camera
        self.K = camera_intrinsics(scene, self.params.width_px, self.params.height_px, camera)
        self._rng = np.random.default_rng(seed)
        m = scene.mj_model
        self.near_m = float(m.vis.map.znear * m.stat.extent)
        self._camera_body = int(m.cam_bodyid[_camera_id(scene, camera)])
        gripper_site = scene.gripper_arm.tcp_site_id
        gripper_body = int(m.site_bodyid[gripper_site])
        self._targets: dict[str, tuple[str, int, frozenset[int]]] = {
            "gripper": ("site", gripper_site, frozenset(_subtree_geoms(m, gripper_body)))
        }
        for obj in scene.objects:
            self._targets[obj.name] = ("body", obj.body_id, frozenset(obj.geom_ids))
        self._centres_b = {o.name: _body_centre(m, o.geom_ids) for o in scene.objects}
        self._period = 1.0 / self.params.rate_hz
        self._next_t = -math.inf
        self._k = 0
        self.estimates: dict[str, PoseEstimate] = {
            name: PoseEstimate(_NAN3, _NAN4, False, -math.inf, np.full(2, np.nan)) for name in self._targets
        }
        self.last_refresh_s = -math.inf
        self._geomid = np.zeros(1, dtype=np.int32)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._targets)

    def state(self) -> TrackerState:
        """Everything :meth:`update` changes (picklable): a job carries it in and out."""
        return TrackerState(
            rng=dict(self._rng.bit_generator.state),
            k=self._k,
            next_t=self._next_t,
            last_refresh_s=self.last_refresh_s,
            estimates=dict(self.estimates),
        )

    def restore(self, state: TrackerState) -> None:
        """Continue from ``state`` (of a tracker of the same scene and parameters)."""
        self._rng.bit_generator.state = state.rng
        self._k = state.k
        self._next_t = state.next_t
        self.last_refresh_s = state.last_refresh_s
        self.estimates = dict(state.estimates)

    def update(self, t: float, data: mujoco.MjData) -> dict[str, PoseEstimate]:
        """The estimates at time ``t`` (s); refreshes from ``data`` at most every ``1/rate_hz``."""
        if t + 1e-9 < self._next_t:
            return self.estimates
        # next sample time on the fixed grid k / rate (skip samples missed by a slow caller)
        self._k = max(self._k + 1, int(math.floor(t / self._period + 1e-9)) + 1)
        self._next_t = self._k * self._period
        self.last_refresh_s = t
        T_wc = camera_pose(self.scene, data, self.camera)
        R_wc, t_wc = T_wc[:3, :3], T_wc[:3, 3]
        new = {}
        for name, (kind, idx, own) in self._targets.items():
            if kind == "site":
                p = np.array(data.site_xpos[idx], dtype=np.float64)
                R = np.asarray(data.site_xmat[idx], dtype=np.float64).reshape(3, 3).copy()
                centre = p
            else:
                p = np.array(data.xpos[idx], dtype=np.float64)
                R = quat_to_matrix(data.xquat[idx])
                centre = p + R @ self._centres_b[name]
            est = self._measure(data, t, R_wc, t_wc, p, R, centre, own)
            new[name] = est if est is not None else self.estimates[name]._replace(visible=False, xy=np.full(2, np.nan))
        self.estimates = new
        return new

    def _measure(
        self,
        data: mujoco.MjData,
        t: float,
        R_wc: FloatArray,
        t_wc: FloatArray,
        p: FloatArray,
        R: FloatArray,
        centre: FloatArray,
        own: frozenset[int],
    ) -> PoseEstimate | None:
        prm, K = self.params, self.K
        X, Y, Z = ((centre - t_wc) @ R_wc).tolist()
        if Z <= self.near_m:
            return None
        x, y = X / Z, Y / Z
        u, v = K.cx_px + K.fx_px * x, K.cy_px + K.fy_px * y
        b = prm.border_px
        if not (b - 0.5 <= u <= K.width_px - 0.5 - b and b - 0.5 <= v <= K.height_px - 0.5 - b):
            return None
        if prm.occlusion and self._occluded(data, t_wc, centre, own):
            return None
        rng = self._rng
        if prm.dropout_probability > 0.0 and rng.random() < prm.dropout_probability:
            return None
        xh = x + rng.normal(0.0, prm.pixel_noise_px / K.fx_px)
        yh = y + rng.normal(0.0, prm.pixel_noise_px / K.fy_px)
        Zh = Z + rng.normal(0.0, prm.depth_noise_m + prm.depth_noise_per_m * Z * Z)
        shift_c = np.array([xh * Zh - X, yh * Zh - Y, Zh - Z])
        p_hat = p + R_wc @ shift_c
        R_hat = R @ exp_so3(rng.normal(0.0, prm.rotation_noise_rad, 3)) if prm.rotation_noise_rad > 0.0 else R
        return PoseEstimate(p_hat, matrix_to_quat(R_hat), True, t, np.array([xh, yh]))

    def _occluded(self, data: mujoco.MjData, cam: FloatArray, centre: FloatArray, own: frozenset[int]) -> bool:
        vec = centre - cam  # ray parameter 1 at the centre
        dist = mujoco.mj_ray(self.scene.mj_model, data, cam, vec, None, 1, self._camera_body, self._geomid)
        return bool(0.0 <= dist < 1.0 - 1e-6 and int(self._geomid[0]) not in own)


def _subtree_geoms(m: mujoco.MjModel, root: int) -> list[int]:
    bodies = {root}
    for b in range(m.nbody):  # parents precede children in MuJoCo's body order
        if int(m.body_parentid[b]) in bodies and b != 0:
            bodies.add(b)
    return [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies]


def _body_centre(m: mujoco.MjModel, geoms: tuple[int, ...]) -> FloatArray:
    """Centre (3,) m in the body frame of a body's geoms (mean of their positions)."""
    return np.mean([np.asarray(m.geom_pos[g], dtype=np.float64) for g in geoms], axis=0)


def ibvs_points_w(
    scene: Scene,
    estimates: dict[str, PoseEstimate],
    target: str,
    *,
    gripper_offset_m: float = 0.08,
    gripper_prior_w: npt.ArrayLike | None = None,
) -> FloatArray:
    """Points (N, 3) m in W for :func:`control.ibvs.camera_arm_qdot` from tracker estimates.

    The gripper gives its TCP and a point ``gripper_offset_m`` back along its approach axis
    (−z of the TCP frame, toward the wrist: the gripper body); ``target`` (an object name) gives
    its centre (its geoms' mean position carried by the estimated body pose). A target never
    seen gives no row, except the gripper when ``gripper_prior_w`` (3,) m is given (e.g. the TCP
    from arm 1's forward kinematics: at the cell's home pose the gripper is beside the camera,
    out of view). Raises :class:`~perception.errors.UnknownNameError` (a ``KeyError``) for an unknown target.
    """
    if target not in estimates or target == "gripper":
        raise UnknownNameError(f"unknown target {target!r}; objects: {[n for n in estimates if n != 'gripper']}")
    pts: list[FloatArray] = []
    g = estimates["gripper"]
    if np.all(np.isfinite(g.p_w)):
        Rg = quat_to_matrix(g.quat_wxyz)
        pts += [g.p_w, g.p_w - gripper_offset_m * Rg[:, 2]]
    elif gripper_prior_w is not None:
        prior = np.asarray(gripper_prior_w, dtype=np.float64)
        if prior.shape != (3,):
            raise ParameterError(f"gripper_prior_w must have shape (3,), got {prior.shape}")
        pts.append(prior)
    o = estimates[target]
    if np.all(np.isfinite(o.p_w)):
        centre_b = _body_centre(scene.mj_model, scene.object(target).geom_ids)
        pts.append(o.p_w + quat_to_matrix(o.quat_wxyz) @ centre_b)
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)
