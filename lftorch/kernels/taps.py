"""Sampling positions of one axis -> the taps that interpolate them: the rules both kernels share.

An axis of a frame has ``n`` hogels and ``a`` directions; an integral-image line (a row or a column) is
``hogel·a + direction``. A source position ``(i, j)`` has data inside the band ``[-0.5, n-0.5] × [-0.5, a-0.5]``
(DESIGN.md §2); there it is clamped into ``[0, n-1] × [0, a-1]``, so the edge band repeats the edge sample.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["BAND_SLACK", "in_band", "round_half_up", "axis_taps", "TAPS_PER_AXIS"]

# Index-space slack when deciding whether a source position lies in the band or on a sample: the float64 maps
# carry rounding of ~1e-13, and a ray exactly on the band's edge (or a sample) must not flicker.
BAND_SLACK = 1e-9

# Taps per 1D position: nearest 1, linear 2, Keys cubic 4 (the axis's 2D taps are their products).
TAPS_PER_AXIS = {"nearest": 1, "bilinear": 2, "bicubic": 4}


def in_band(i: Tensor, j: Tensor, n: int, a: int) -> Tensor:
    """Where the source position ``(i, j)`` has data (bool, the shape of ``i``)."""
    return ((i >= -0.5 - BAND_SLACK) & (i <= n - 0.5 + BAND_SLACK)
            & (j >= -0.5 - BAND_SLACK) & (j <= a - 0.5 + BAND_SLACK))


def round_half_up(k: Tensor) -> Tensor:
    """``floor(k + 0.5)``, with ties within :data:`BAND_SLACK` going up: the one tie rule of ``nearest``
    (scipy.ndimage's order 0)."""
    return torch.floor(k + (0.5 + BAND_SLACK))


def _cubic(t: Tensor, a: float = -0.75) -> Tensor:
    """Keys' cubic convolution weight at distance ``|t|`` (``a = -0.75``, as torch's bicubic)."""
    t = t.abs()
    near = ((a + 2) * t - (a + 3)) * t * t + 1
    far = ((a * t - 5 * a) * t + 8 * a) * t - 4 * a
    return torch.where(t <= 1, near, torch.where(t < 2, far, torch.zeros_like(t)))


def _taps_1d(k: Tensor, size: int, mode: str) -> tuple[Tensor, Tensor]:
    """Indices and weights ``(..., taps)`` interpolating positions ``k`` (already clamped into ``[0, size-1]``)."""
    if mode == "nearest":
        return round_half_up(k).clamp(max=size - 1).unsqueeze(-1), torch.ones_like(k).unsqueeze(-1)
    # a position within the slack of a sample is that sample: its weights are exactly 0 and 1
    near = torch.round(k)
    k = torch.where((k - near).abs() <= BAND_SLACK, near, k)
    base = torch.floor(k)
    if mode == "bilinear":
        frac = (k - base).unsqueeze(-1)
        offsets = torch.arange(2, dtype=k.dtype, device=k.device)
        weights = torch.cat([1 - frac, frac], dim=-1)
    else:
        offsets = torch.arange(-1, 3, dtype=k.dtype, device=k.device)
        weights = _cubic(k.unsqueeze(-1) - (base.unsqueeze(-1) + offsets))
    return (base.unsqueeze(-1) + offsets).clamp(0, size - 1), weights


def axis_taps(i: Tensor, j: Tensor, n: int, a: int, mode: str) -> tuple[Tensor, Tensor, Tensor]:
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
    ii, wi = _taps_1d(i.clamp(0, n - 1), n, mode)
    jj, wj = _taps_1d(j.clamp(0, a - 1), a, mode)
    shape = (i.shape[0], i.shape[1] * i.shape[2], TAPS_PER_AXIS[mode] ** 2)
    line = (ii.unsqueeze(-1) * a + jj.unsqueeze(-2)).long().reshape(shape)
    weight = (wi.unsqueeze(-1) * wj.unsqueeze(-2)).reshape(shape)
    weight = torch.where(valid.reshape(*shape[:2], 1), weight, torch.zeros((), dtype=weight.dtype))
    return line, weight, valid

