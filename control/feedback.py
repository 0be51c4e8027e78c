"""Damping of the master feedback (seed 001, eq. 2 and eq. 19).

Seed 001 is ``shared/seeds/001_3c3a64885f4bcf6f.txt``. Every mode adds a viscous term to the
wrench it renders on the master handle::

    τ = τ_c (+ τ_g) − B v_m,    B = blockdiag(B_lin I₃, B_rot I₃),

with ``v_m = [ṗ_m; ω_m]`` (6,) in W, ``B_lin`` (N·s/m) and ``B_rot`` (N·m·s/rad) ≥ 0. The text
writes ``+B v_m``; with B positive that injects power, so the sign is the dissipative one
(``docs/conventions.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError
from control.params import PageWidget, tunable

__all__ = ["DampingParams"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DampingParams:
    """The damping ``B`` of eq. 2 / eq. 19 (live-tunable in every mode).

    - ``B_lin_Ns_per_m`` (N·s/m, ≥ 0), ``B_rot_Nms_per_rad`` (N·m·s/rad, ≥ 0): the diagonal of
      ``B``; the defaults (20 N·s/m, 0.2 N·m·s/rad) damp the 0.5 kg virtual master against the
      guidance slope of eq. 11.
    - ``B`` (6,) (derived, read-only): ``[B_lin]·3 + [B_rot]·3``; the term is ``−B * v_m``.
    """

    B_lin_Ns_per_m: float = tunable(
        20.0,
        name="B_lin_Ns_per_m",
        lo=0.0,
        hi=200.0,
        unit="N·s/m",
        doc="translational damping B (eq. 2)",
        page=PageWidget("B linear (N·s/m)", lo=0.0, hi=100.0, step=0.5),
    )
    B_rot_Nms_per_rad: float = tunable(
        0.2,
        name="B_rot_Nms_per_rad",
        lo=0.0,
        hi=5.0,
        unit="N·m·s/rad",
        doc="rotational damping B (eq. 2)",
        page=PageWidget("B angular (N·m·s/rad)", lo=0.0, hi=2.0, step=0.01),
    )

    B: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("B_lin_Ns_per_m", "B_rot_Nms_per_rad"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ParameterError(f"{name} must be finite and in [0, inf), got {value!r}")
            object.__setattr__(self, name, float(value))
        B = np.array([self.B_lin_Ns_per_m] * 3 + [self.B_rot_Nms_per_rad] * 3)
        B.setflags(write=False)
        object.__setattr__(self, "B", B)
