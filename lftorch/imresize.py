"""MATLAB's ``imresize`` (bicubic), the degradation the light-field super-resolution data sets are made with.

BasicLFSR's ``Generate_Data_for_Training.m`` / ``..._Test.m`` (and its Python port), DistgSSR and the NTIRE LF-SR
challenge make low-resolution views with ``imresize(view, 1/scale)``; a model trained on that degradation is
scored on it, so the low-resolution inputs must be made the same way. MATLAB's algorithm, per axis:

- output length ``ceil(scale · n)`` (or the size asked for, the scale then ``out / n``);
- output sample ``x = 1 … out`` (1-based) centred on input coordinate ``u = x / scale + (1 - 1/scale) / 2``;
- Keys' cubic kernel (``a = -0.5``), and when shrinking with antialiasing the kernel stretched by ``1/scale``
  (``scale · k(scale · d)``, width ``4 / scale``); the taps ``floor(u - width/2) + 0 … ceil(width) + 1``, weights
  normalised to sum 1;
- taps outside the image mirrored with the edge sample repeated (``[1:n, n:-1:1]``, periodically).

torch's ``interpolate(mode="bicubic", antialias=True)`` differs (``a = -0.75``, clamped borders), as does
``kornia.geometry.rescale``; they are not substitutes here.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Sequence

import torch
from torch import Tensor

from .frame import Frame
from .layout import to_integral, to_views

__all__ = ["imresize", "resize_taps", "imresize_light_field"]


def _cubic(x: Tensor) -> Tensor:
    """Keys' cubic convolution kernel with ``a = -0.5`` (MATLAB's ``cubic``)."""
    ax = x.abs()
    near = (1.5 * ax**3 - 2.5 * ax**2 + 1) * (ax <= 1)
    far = (-0.5 * ax**3 + 2.5 * ax**2 - 4 * ax + 2) * ((ax > 1) & (ax <= 2))
    return near + far


def resize_taps(n_in: int, n_out: int, scale: float, *, antialias: bool = True) -> tuple[Tensor, Tensor]:
    """MATLAB's bicubic ``imresize`` along one axis (the module docstring): for each output sample the input indices
    (0-based, mirrored into ``[0, n_in)``) and weights it sums, both ``(n_out, taps)``, float64 weights."""
    shrink = scale < 1 and antialias
    width = 4.0 / scale if shrink else 4.0
    x = torch.arange(1, n_out + 1, dtype=torch.float64)
    u = x / scale + 0.5 * (1 - 1 / scale)
    left = torch.floor(u - width / 2)
    taps = left[:, None] + torch.arange(math.ceil(width) + 2, dtype=torch.float64)  # 1-based input indices
    d = u[:, None] - taps
    weights = scale * _cubic(scale * d) if shrink else _cubic(d)
    weights = weights / weights.sum(1, keepdim=True)
    k = (taps.long() - 1) % (2 * n_in)  # mirrored, edge repeated: [1 … n, n … 1], periodically
    return torch.where(k < n_in, k, 2 * n_in - 1 - k), weights


def _resize_matrix(n_in: int, n_out: int, scale: float, antialias: bool) -> Tensor:
    """The taps as a dense ``(n_out, n_in)`` matrix: one matmul per axis, far faster than gathering the taps and
    smaller than their gathered copy of the image (``n_out · n_in`` against ``image size · taps``)."""
    index, weights = resize_taps(n_in, n_out, scale, antialias=antialias)
    return torch.zeros(n_out, n_in, dtype=torch.float64).scatter_add_(1, index, weights)


def imresize(image: Tensor, scale: float | None = None, *, size: Sequence[int] | None = None,
             antialias: bool = True) -> Tensor:
    """MATLAB's ``imresize(image, scale)`` / ``imresize(image, [rows, cols])``, bicubic, on the last two axes.

    Args:
        image: ``(..., H, W)``, floating point (returned in its dtype, computed in float64) or uint8 (rounded and
            clipped to 0…255, as MATLAB does).
        scale: one factor for both axes (the output ``ceil(scale·H) × ceil(scale·W)``), or
        size: the output ``(rows, cols)``, each axis scaled by ``out / in``.
        antialias: MATLAB's ``'Antialiasing'`` (on by default for bicubic): when shrinking, the kernel widened
            by ``1 / scale``.

    Returns:
        ``(..., rows, cols)``.

    Example:
        >>> x = torch.arange(1.0, 9.0).reshape(1, 8)
        >>> imresize(x, size=(1, 4))  # MATLAB: imresize(1:8, [1 4]) = 1.4492 3.4883 5.5117 7.5508
        tensor([[1.4492, 3.4883, 5.5117, 7.5508]])
    """
    if image.ndim < 2:
        raise ValueError(f"imresize: expected an image (..., H, W), got shape {tuple(image.shape)}")
    if (scale is None) == (size is None):
        raise ValueError("imresize: give one of scale= and size=")
    if not (image.is_floating_point() or image.dtype == torch.uint8):
        raise ValueError(f"imresize: expected a floating-point or uint8 image, got {image.dtype}")
    n_in = tuple(image.shape[-2:])
    if min(n_in) < 1:
        raise ValueError(f"imresize: an empty image, shape {tuple(image.shape)}")
    if scale is not None:
        if not (isinstance(scale, Real) and not isinstance(scale, bool) and math.isfinite(scale) and scale > 0):
            raise ValueError(f"imresize: scale must be a positive number, got {scale!r}")
        n_out, scales = tuple(math.ceil(scale * n) for n in n_in), (float(scale),) * 2
    else:
        n_out = tuple(size)
        if len(n_out) != 2 or not all(isinstance(n, Integral) and not isinstance(n, bool) and n > 0 for n in n_out):
            raise ValueError(f"imresize: size must be two positive integers (rows, cols), got {size!r}")
        n_out = tuple(int(n) for n in n_out)
        scales = tuple(o / n for o, n in zip(n_out, n_in))
    rows, cols = (_resize_matrix(a, b, s, antialias) for a, b, s in zip(n_in, n_out, scales))
    out = rows @ image.double() @ cols.T
    if image.dtype == torch.uint8:
        return out.round().clamp(0, 255).to(torch.uint8)
    return out.to(image.dtype)


def imresize_light_field(lf: Tensor, frame: Frame, scale: float, *, antialias: bool = True) -> tuple[Tensor, Frame]:
    """Every view of an integral image resized by :func:`imresize` (the LF-SR degradation): ``(lf, frame)`` with
    ``ceil(scale · N)`` hogels per axis on the same frame extent.

    Args:
        lf: integral image ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, …)`` of ``frame``.
        frame: its frame.
        scale: e.g. ``1/2``, ``1/4`` for the ×2, ×4 data sets.
    """
    views = to_views(lf, frame)
    small = imresize(views, scale, antialias=antialias)
    ny, nx = small.shape[-2:]
    return to_integral(small), frame.replace(hogels=(nx, ny))
