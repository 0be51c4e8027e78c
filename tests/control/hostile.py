"""Hostile rotation samples for the control tests: near identity, angle ≈ π, w ≈ ±1, w ≈ 0."""

from __future__ import annotations

import math

import numpy as np

_AXES = np.array(
    [
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [1.0, 1.0, 1.0],
        [-1.0, 2.0, 0.5],
        [1e-9, 0.0, 1.0],
    ]
)
_AXES = _AXES / np.linalg.norm(_AXES, axis=1, keepdims=True)
_HOSTILE_ANGLES = (0.0, 1e-15, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9, math.pi)


def hostile_rotvecs(seed: int = 0, n_random: int = 60) -> np.ndarray:
    """Rotation vectors (N, 3) with angles in [0, π]: hostile angles on several axes plus random ones."""
    rng = np.random.default_rng(seed)
    out = [a * ax for ax in _AXES for a in _HOSTILE_ANGLES]
    axes = rng.normal(size=(n_random, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, math.pi, size=n_random)
    out.extend(angles[:, None] * axes)
    return np.array(out)


def hostile_quats(seed: int = 0, n_random: int = 60) -> np.ndarray:
    """Unit quaternions (N, 4) (w, x, y, z) including w ≈ ±1, w ≈ 0 and both signs."""
    rng = np.random.default_rng(seed)
    qs = []
    for rv in hostile_rotvecs(seed, n_random):
        th = float(np.linalg.norm(rv))
        axis = rv / th if th > 0 else np.array([1.0, 0.0, 0.0])
        q = np.concatenate([[math.cos(th / 2)], math.sin(th / 2) * axis])
        qs.append(q)
        qs.append(-q)
    qs.append(rng.normal(size=4))
    arr = np.array(qs)
    return arr / np.linalg.norm(arr, axis=1, keepdims=True)
