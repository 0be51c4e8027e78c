"""Movement smoothness: the spectral arc length (SPARC) of a speed profile.

Balasubramanian, Melendez-Calderon, Roby-Brami and Burdet, "On the analysis of movement
smoothness", J. NeuroEng. Rehabil. 12:112 (2015), §"Spectral arc length". For a speed profile
``v(t)`` sampled at ``fs`` with Fourier magnitude ``V(f)``, normalised ``V̂(f) = V(f)/V(0)``:

    SPARC = −∫₀^{f_c} √( (1/f_c)² + (dV̂/df)² ) df,
    f_c   = min{ f_c,max , min{ f : V̂(r) < V̄  ∀ r > f } }

i.e. minus the arc length of the magnitude spectrum over ``[0, f_c]`` with the frequency axis
scaled to unit length, cut where the spectrum falls for good below ``V̄`` (amplitude threshold
0.05) and at most ``f_c,max`` (10 Hz, above human movement). Smoother movements have shorter
spectra: SPARC closer to 0 (a single Gaussian or minimum-jerk bump ≈ −1.4 to −1.6; a jerky
movement of several sub-movements well below −2). It is dimensionless and does not depend on the
movement's amplitude or duration.

The integral is evaluated as the paper's reference does: the spectrum on an FFT grid zero-padded
to ``2^(⌈log₂ N⌉ + pad_level)`` points, the arc length as the sum of the polygon's segment
lengths, the band from the first to the last bin of ``[0, f_c,max]`` at or above ``V̄``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from control.errors import ParameterError, ShapeError

F_CUT_MAX_HZ = 10.0  # f_c,max
AMPLITUDE_THRESHOLD = 0.05  # V̄
PAD_LEVEL = 4


def sparc(
    speed: npt.ArrayLike,
    fs_hz: float,
    *,
    f_cut_max_hz: float = F_CUT_MAX_HZ,
    amplitude_threshold: float = AMPLITUDE_THRESHOLD,
    pad_level: int = PAD_LEVEL,
) -> float:
    """SPARC (module docstring) of ``speed`` (N,) sampled at ``fs_hz``; 0.0 for a profile with no
    motion (all zero). Raises :class:`ShapeError` for fewer than 2 samples or a non-finite one,
    :class:`ParameterError` for a non-positive rate, cut-off or threshold."""
    v = np.asarray(speed, dtype=float)
    if v.ndim != 1 or len(v) < 2:
        raise ShapeError(f"speed must be (N,) with N >= 2, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ShapeError("speed holds non-finite samples")
    for name, x in (("fs_hz", fs_hz), ("f_cut_max_hz", f_cut_max_hz), ("amplitude_threshold", amplitude_threshold)):
        if not (math.isfinite(x) and x > 0):
            raise ParameterError(f"{name} must be positive, got {x}")
    if pad_level < 0:
        raise ParameterError(f"pad_level must be >= 0, got {pad_level}")
    nfft = 1 << (math.ceil(math.log2(len(v))) + pad_level)
    mag = np.abs(np.fft.rfft(v, nfft))
    peak = float(mag.max())
    if peak == 0.0:
        return 0.0
    mag /= peak
    f = np.arange(len(mag)) * (fs_hz / nfft)
    band = f <= f_cut_max_hz
    f, mag = f[band], mag[band]
    above = np.flatnonzero(mag >= amplitude_threshold)
    f, mag = f[above[0] : above[-1] + 1], mag[above[0] : above[-1] + 1]
    if len(f) < 2:
        return 0.0
    df = np.diff(f) / (f[-1] - f[0])
    return -float(np.sum(np.sqrt(df * df + np.diff(mag) ** 2)))
