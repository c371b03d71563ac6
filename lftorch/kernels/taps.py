"""Sampling positions of one axis -> the taps that interpolate them: the rules both kernels share.

An axis of a frame has ``n`` hogels and ``a`` directions; an integral-image line (a row or a column) is
``hogel·a + direction``. A source position ``(i, j)`` has data inside the band ``[-0.5, n-0.5] × [-0.5, a-0.5]``
(README: the geometry); there it is clamped into ``[0, n-1] × [0, a-1]``, so the edge band repeats the edge sample.

:func:`in_band`, :func:`round_half_up` and :func:`cubic` take torch tensors (the ``grid_sample`` path, the ONNX
graph) or numpy arrays; :data:`BAND_SLACK`, :data:`CUBIC_A` and :data:`TAPS_PER_AXIS` travel to ``tables.cpp`` in
each call's argument struct, so that C++ holds no copy of them.
:func:`axis_taps` is the rules in numpy, whole arrays at a time: the fused kernel's table builder
(``tables.cpp``) follows it step for step, in the same float64 arithmetic (the tests compare the two tables),
and ``lftorch bench`` counts the lines a workload needs with it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BAND_SLACK", "CUBIC_A", "in_band", "round_half_up", "cubic", "keys_near", "keys_far", "tap_offsets",
           "axis_taps", "line_taps", "TAPS_PER_AXIS"]

# Index-space slack when deciding whether a source position lies in the band or on a sample: the float64 maps
# carry rounding of ~1e-13, and a ray exactly on the band's edge (or a sample) must not flicker.
BAND_SLACK = 1e-9

# Taps per 1D position: nearest 1, linear 2, Keys cubic 4 (the axis's 2D taps are their products).
TAPS_PER_AXIS = {"nearest": 1, "bilinear": 2, "bicubic": 4}

# Keys' cubic convolution parameter: -0.75, as torch's bicubic (grid_sample, interpolate) and OpenCV.
CUBIC_A = -0.75


def in_band(i, j, n: int, a: int, slack: float = BAND_SLACK):
    """Where the source position ``(i, j)`` has data (bool, the shape and kind of ``i``). ``slack``: how far past
    the band's edge a position still counts (the exported graph widens it for float32 runtimes)."""
    return (i >= -0.5 - slack) & (i <= n - 0.5 + slack) & (j >= -0.5 - slack) & (j <= a - 0.5 + slack)


def round_half_up(k, slack: float = BAND_SLACK):
    """``floor(k + 0.5)``, with ties within ``slack`` going up: the one tie rule of ``nearest``
    (scipy.ndimage's order 0)."""
    return (k + (0.5 + slack)).floor() if hasattr(k, "floor") else np.floor(k + (0.5 + slack))


def tap_offsets(mode: str) -> tuple[int, ...]:
    """The taps of a 1D position ``k`` as offsets from ``floor(k)`` (nearest: from ``round_half_up(k)``)."""
    return {"nearest": (0,), "bilinear": (0, 1), "bicubic": (-1, 0, 1, 2)}[mode]


def keys_near(t, a: float = CUBIC_A):
    """Keys' cubic weight for ``|t| <= 1`` (``t`` there already non-negative), any array or tensor type."""
    return ((a + 2) * t - (a + 3)) * t * t + 1


def keys_far(t, a: float = CUBIC_A):
    """Keys' cubic weight for ``1 < |t| < 2`` (``t`` there already non-negative)."""
    return ((a * t - 5 * a) * t + 8 * a) * t - 4 * a


def cubic(t, a: float = CUBIC_A):
    """Keys' cubic convolution weight at distance ``|t|`` (numpy arrays or torch tensors), in the order of
    operations tables.cpp follows. A graph that knows which piece each tap lies on (the 4 taps of a fraction ``f``
    are at ``f+1, f, 1-f, 2-f``) may call :func:`keys_near` / :func:`keys_far` directly."""
    t = abs(t)
    near, far = keys_near(t, a), keys_far(t, a)
    if isinstance(t, np.ndarray) or np.isscalar(t):
        return np.where(t <= 1, near, np.where(t < 2, far, 0.0))
    return near.where(t <= 1, far.where(t < 2, far.new_zeros(())))


def _taps_1d(k: np.ndarray, size: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Indices and weights ``(..., taps)`` interpolating positions ``k`` (already clamped into ``[0, size-1]``)."""
    if mode == "nearest":
        return np.minimum(round_half_up(k), size - 1)[..., None], np.ones_like(k)[..., None]
    # a position within the slack of a sample is that sample: its weights are exactly 0 and 1
    near = np.round(k)
    k = np.where(np.abs(k - near) <= BAND_SLACK, near, k)
    base = np.floor(k)[..., None]
    offsets = np.array(tap_offsets(mode), dtype=np.float64)
    if mode == "bilinear":
        frac = k[..., None] - base
        weights = np.concatenate([1 - frac, frac], axis=-1)
    else:
        weights = cubic(k[..., None] - (base + offsets))
    return np.clip(base + offsets, 0, size - 1), weights


def axis_taps(i: np.ndarray, j: np.ndarray, n: int, a: int, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The source lines and weights that interpolate the positions ``(i, j)`` of one axis.

    Args:
        i, j: source hogel and direction indices, float64 ``(B, M, K)``.
        n, a: the source axis's hogels and directions.
        mode: ``"nearest"``, ``"bilinear"`` or ``"bicubic"``.

    Returns:
        ``line (B, M·K, T)`` int64 (``hogel·a + direction``), ``weight (B, M·K, T)`` float64 (0 where the ray has
        no data; a clamped edge may repeat a line) and ``valid (B, M, K)`` bool; ``T`` is 1, 4 or 16.
    """
    valid = in_band(i, j, n, a)
    ii, wi = _taps_1d(np.clip(i, 0, n - 1), n, mode)
    jj, wj = _taps_1d(np.clip(j, 0, a - 1), a, mode)
    shape = (i.shape[0], i.shape[1] * i.shape[2], TAPS_PER_AXIS[mode] ** 2)
    line = (ii[..., :, None] * a + jj[..., None, :]).astype(np.int64).reshape(shape)
    weight = (wi[..., :, None] * wj[..., None, :]).reshape(shape)
    weight[~valid.reshape(shape[:2])] = 0.0
    return line, weight, valid


def line_taps(i: np.ndarray, n: int, mode: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hogel taps of positions ``i`` (float64, any shape) on a whole direction of an axis of ``n`` hogels:
    :func:`axis_taps`' rules along hogels alone (what it gives at an integer direction ``j``, whose own tap
    weighs 1), without working out direction taps.

    Returns:
        ``hogel (..., T)`` int64, ``weight (..., T)`` float64 (0 outside the band) and ``valid (...)`` bool;
        ``T`` is 1, 2 or 4.
    """
    valid = (i >= -0.5 - BAND_SLACK) & (i <= n - 0.5 + BAND_SLACK)
    hogel, weight = _taps_1d(np.clip(i, 0, n - 1), n, mode)
    return hogel.astype(np.int64), np.where(valid[..., None], weight, 0.0), valid
