"""The settings of the virtual RGB-D scan of seed 001 §3.1: one frozen, validated dataclass.

This module owns :class:`ScanParams`, the parameters every stage of the scan reads (the
viewpoints, the sensor model, the calibration error, the registration, the crop box) and that
key its cache (:mod:`perception.scan_cache`). Seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``;
the equations they enter are in the docstrings of :mod:`perception.viewpoints`,
:mod:`perception.depth`, :mod:`perception.registration` and :mod:`perception.scan`. SI units,
named in the fields; an invalid value raises :class:`~perception.errors.ScanError` naming the
field and the allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from perception.errors import ScanError

__all__ = ["ScanParams"]


@dataclass(frozen=True)
class ScanParams:
    """Parameters of :func:`perception.scan.scan` (seed 001 §3.1); units in the names, validated on creation.

    Views (:mod:`perception.viewpoints`): ``n_views``, ``view_distance_m``,
    ``view_elevations_rad``, ``look_at_m``. Sensor (:mod:`perception.depth`): ``width_px``,
    ``height_px``, ``fovy_rad``, ``min_range_m``, ``max_range_m``, ``noise_k_per_m``,
    ``max_incidence_rad``, ``dropout_prob``; calibration error of the believed poses:
    ``calib_sigma_m``, ``calib_sigma_rad``. Registration (:mod:`perception.registration`):
    ``voxel_m``, ``icp_coarse_m``, ``icp_fine_m``, ``icp_max_iter``, ``min_fitness``,
    ``loop_neighbours``. Crop (:mod:`perception.workspace`): ``crop_box_m``, ``crop_height_m``.
    ``seed``: noise and calibration error.
    """

    n_views: int = 18
    width_px: int = 320
    height_px: int = 240
    fovy_rad: float | None = None  # None: the wrist camera's fovy in the MJCF (55°)
    min_range_m: float = 0.2
    max_range_m: float = 1.5
    noise_k_per_m: float = 1.5e-3  # σ_z = k z²
    max_incidence_rad: float = math.radians(75.0)
    dropout_prob: float = 0.01
    calib_sigma_m: float = 0.004  # RMS norm of the per-view translation error
    calib_sigma_rad: float = math.radians(0.7)  # RMS angle of the per-view rotation error
    voxel_m: float = 0.004
    icp_coarse_m: float = 0.03  # coarse max correspondence distance (capture range of the calibration error)
    icp_fine_m: float | None = None  # None: 1.5 voxel_m
    icp_max_iter: int = 30
    min_fitness: float = 0.3  # an ICP edge with a lower fine fitness is dropped
    loop_neighbours: int = 3  # loop edges per view to its nearest views (camera centres)
    view_distance_m: float = 0.55
    view_elevations_rad: tuple[float, ...] = (math.radians(45.0), math.radians(70.0))
    look_at_m: tuple[float, float, float] | None = None  # None: centre of the layout region
    crop_box_m: tuple[float, float, float, float, float, float] | None = None  # x0 x1 y0 y1 z0 z1
    crop_height_m: float = 0.30  # height of the default crop box above the table top
    seed: int = 0

    def __post_init__(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ScanError(f"ScanParams: {what}")

        for name in ("n_views", "width_px", "height_px", "icp_max_iter", "loop_neighbours", "seed"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool), f"{name} must be an int, got {v!r}")
        need(2 <= self.n_views <= 200, f"n_views must be in [2, 200], got {self.n_views}")
        need(8 <= self.width_px <= 4096, f"width_px must be in [8, 4096], got {self.width_px}")
        need(8 <= self.height_px <= 4096, f"height_px must be in [8, 4096], got {self.height_px}")
        need(self.icp_max_iter >= 1, f"icp_max_iter must be >= 1, got {self.icp_max_iter}")
        need(self.loop_neighbours >= 0, f"loop_neighbours must be >= 0, got {self.loop_neighbours}")
        need(self.seed >= 0, f"seed must be >= 0, got {self.seed}")
        floats = {
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
            "noise_k_per_m": self.noise_k_per_m,
            "max_incidence_rad": self.max_incidence_rad,
            "dropout_prob": self.dropout_prob,
            "calib_sigma_m": self.calib_sigma_m,
            "calib_sigma_rad": self.calib_sigma_rad,
            "voxel_m": self.voxel_m,
            "icp_coarse_m": self.icp_coarse_m,
            "min_fitness": self.min_fitness,
            "view_distance_m": self.view_distance_m,
            "crop_height_m": self.crop_height_m,
        }
        for name, v in floats.items():
            need(isinstance(v, int | float) and math.isfinite(v), f"{name} must be a finite number, got {v!r}")
        need(
            0.0 < self.min_range_m < self.max_range_m,
            f"need 0 < min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}",
        )
        need(self.noise_k_per_m >= 0.0, f"noise_k_per_m must be >= 0, got {self.noise_k_per_m}")
        need(
            0.0 < self.max_incidence_rad <= math.pi / 2,
            f"max_incidence_rad must be in (0, π/2], got {self.max_incidence_rad}",
        )
        need(0.0 <= self.dropout_prob < 1.0, f"dropout_prob must be in [0, 1), got {self.dropout_prob}")
        need(self.calib_sigma_m >= 0.0, f"calib_sigma_m must be >= 0, got {self.calib_sigma_m}")
        need(0.0 <= self.calib_sigma_rad < 0.5, f"calib_sigma_rad must be in [0, 0.5) rad, got {self.calib_sigma_rad}")
        need(0.0005 <= self.voxel_m <= 0.05, f"voxel_m must be in [0.0005, 0.05] m, got {self.voxel_m}")
        need(self.icp_coarse_m > 0.0, f"icp_coarse_m must be > 0, got {self.icp_coarse_m}")
        if self.icp_fine_m is not None:
            need(
                math.isfinite(self.icp_fine_m) and 0.0 < self.icp_fine_m <= self.icp_coarse_m,
                f"icp_fine_m must be in (0, icp_coarse_m] or None, got {self.icp_fine_m}",
            )
        need(0.0 <= self.min_fitness <= 1.0, f"min_fitness must be in [0, 1], got {self.min_fitness}")
        need(
            self.min_range_m < self.view_distance_m < self.max_range_m,
            f"view_distance_m must lie in the sensor range, got {self.view_distance_m}",
        )
        need(self.crop_height_m > 0.0, f"crop_height_m must be > 0, got {self.crop_height_m}")
        if self.fovy_rad is not None:
            need(
                isinstance(self.fovy_rad, int | float) and 0.0 < self.fovy_rad < math.pi,
                f"fovy_rad must be in (0, π) or None, got {self.fovy_rad!r}",
            )
        els = self.view_elevations_rad
        need(
            isinstance(els, tuple) and 1 <= len(els) <= self.n_views,
            f"view_elevations_rad must be a tuple of 1..n_views angles, got {els!r}",
        )
        need(all(0.0 < e < math.pi / 2 for e in els), f"view_elevations_rad must lie in (0, π/2), got {els!r}")
        if self.look_at_m is not None:
            need(
                len(self.look_at_m) == 3 and all(map(math.isfinite, self.look_at_m)),
                f"look_at_m must be 3 finite numbers, got {self.look_at_m!r}",
            )
        if self.crop_box_m is not None:
            b = self.crop_box_m
            need(
                len(b) == 6 and all(map(math.isfinite, b)) and b[0] < b[1] and b[2] < b[3] and b[4] < b[5],
                f"crop_box_m must be (x0, x1, y0, y1, z0, z1) with x0 < x1, y0 < y1, z0 < z1, got {b!r}",
            )

    @property
    def icp_fine_distance_m(self) -> float:
        return self.icp_fine_m if self.icp_fine_m is not None else 1.5 * self.voxel_m
