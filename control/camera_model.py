"""The pinhole camera model of the console's cameras (OpenCV convention).

This module owns the one camera model, :class:`CameraIntrinsics`: image size, focal lengths and
principal point in pixels; normalised ↔ pixel coordinates, the rays of the pixels and the
back-projection of a depth image. It serves the camera arm's visual servoing (seed 000 §III-E,
:mod:`control.ibvs`), the camera image and tracker of arm 2 (:mod:`perception.camera`,
:mod:`perception.tracker`) and the wrist RGB-D camera of the scan (seed 001 §3.1,
:mod:`perception.depth`); the cameras' intrinsics and poses in a scene are
:mod:`perception.cameras`. Camera frame C: z the optical axis forward, x right, y down; a point
``p_C = (X, Y, Z)`` is at normalised coordinates ``(x, y) = (X/Z, Y/Z)`` and pixel
``(u, v) = (c_x + f_x x, c_y + f_y y)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError

__all__ = ["CameraIntrinsics"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class CameraIntrinsics:
    """Pinhole intrinsics: ``u = c_x + f_x x``, ``v = c_y + f_y y`` (pixels, OpenCV convention).

    Integer pixel coordinates are pixel *centres* (pixel ``(0, 0)`` covers ``[−½, ½]²``), ``u``
    to the right, ``v`` down, row ``v`` of an ``(H, W)`` image. ``f_x``, ``f_y`` in pixels per
    unit of normalised coordinate. Keyword-only fields (``width_px``, ``height_px``, ``fx_px``,
    ``fy_px``, ``cx_px``, ``cy_px``), validated; :meth:`from_fovy` builds one from MuJoCo's
    vertical field of view.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ParameterError(f"{name} must be a positive int, got {v!r}")
        for name in ("fx_px", "fy_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ParameterError(f"{name} must be finite and in (0, inf) px, got {v!r}")
        for name in ("cx_px", "cy_px"):
            if not math.isfinite(getattr(self, name)):
                raise ParameterError(f"{name} must be finite, got {getattr(self, name)!r}")

    @classmethod
    def from_fovy(cls, *, fovy_rad: float, width_px: int, height_px: int) -> CameraIntrinsics:
        """Square pixels and a centred principal point from the *vertical* field of view (MuJoCo's
        ``fovy``): ``f = (H/2) / tan(fovy/2)``, ``c = ((W − 1)/2, (H − 1)/2)``."""
        if not (math.isfinite(fovy_rad) and 0.0 < fovy_rad < math.pi):
            raise ParameterError(f"fovy_rad must be in (0, pi) rad, got {fovy_rad!r}")
        f = 0.5 * height_px / math.tan(0.5 * fovy_rad)
        return cls(
            width_px=int(width_px),
            height_px=int(height_px),
            fx_px=f,
            fy_px=f,
            cx_px=0.5 * (width_px - 1),
            cy_px=0.5 * (height_px - 1),
        )

    @property
    def half_extent_norm(self) -> tuple[float, float]:
        """Image half-width and half-height in normalised coordinates ``(W/(2 f_x), H/(2 f_y))``."""
        return 0.5 * self.width_px / self.fx_px, 0.5 * self.height_px / self.fy_px

    def to_pixels(self, xy: npt.ArrayLike) -> FloatArray:
        """Pixel coordinates (N, 2) ``(u, v)`` of normalised coordinates ``xy`` (N, 2)."""
        a = _points2(xy, "xy")
        return np.column_stack((self.cx_px + self.fx_px * a[:, 0], self.cy_px + self.fy_px * a[:, 1]))

    def to_normalised(self, uv: npt.ArrayLike) -> FloatArray:
        """Normalised coordinates (N, 2) ``(x, y)`` of pixel coordinates ``uv`` (N, 2)."""
        a = _points2(uv, "uv")
        return np.column_stack(((a[:, 0] - self.cx_px) / self.fx_px, (a[:, 1] - self.cy_px) / self.fy_px))

    def rays(self) -> FloatArray:
        """(H·W, 3) rays ``((u − c_x)/f_x, (v − c_y)/f_y, 1)`` in C, row-major over (v, u).

        The hit distance along a ray is the z-depth ``z``, and ``p_C = z r`` (back-projection).
        """
        u, v = np.meshgrid(np.arange(self.width_px, dtype=float), np.arange(self.height_px, dtype=float))
        r = np.stack([(u - self.cx_px) / self.fx_px, (v - self.cy_px) / self.fy_px, np.ones_like(u)], axis=-1)
        return r.reshape(-1, 3)

    def backproject(self, depth: npt.ArrayLike) -> FloatArray:
        """(H, W, 3) points ``p_C = z r`` m of a depth image (H, W) in m; NaN where depth is NaN."""
        z = np.asarray(depth, dtype=float)
        if z.shape != (self.height_px, self.width_px):
            raise ShapeError(f"depth must have shape ({self.height_px}, {self.width_px}), got {z.shape}")
        return np.asarray(self.rays().reshape(self.height_px, self.width_px, 3) * z[..., None], dtype=np.float64)

    def project(self, points_c: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Pixel coordinates (N, 2) ``(u, v)`` and depths ``z`` (N,) m of points (N, 3) m in C."""
        p = np.asarray(points_c, dtype=float).reshape(-1, 3)
        z = p[:, 2]
        uv = np.stack([self.fx_px * p[:, 0] / z + self.cx_px, self.fy_px * p[:, 1] / z + self.cy_px], axis=1)
        return uv, z


def _points2(a: npt.ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
        raise ShapeError(f"{name} must have shape (N, 2) with N >= 1, got {np.shape(a)}")
    return arr
