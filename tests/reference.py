"""An independent implementation of DESIGN.md §2, written from the formulas, for the tests.

It shares nothing with ``lftorch.translation``: source positions come straight from the per-axis formulas
(no matrices), and the 4D interpolation is either ``scipy.ndimage.map_coordinates`` on the full 4D
array or an explicit tensor product of 1D interpolation weights.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from lftorch import Frame


def pixel_rays(frame: Frame, axis: int, z: float | None = None):
    """``(x, t)`` of every (hogel, direction) of one axis, ``(N, A)`` arrays, from §2's formulas."""
    z = frame.z if z is None else z
    n, a = frame.hogels[axis], frame.directions[axis]
    w, c = frame.size[axis], frame.center[axis]
    i = np.arange(n)[:, None]
    j = np.arange(a)[None, :]
    x = c + ((i + 0.5) / n - 0.5) * w
    kappa = 0.0 if frame.convergence is None else -1.0 / (frame.convergence - z)
    t = ((j + 0.5) / a * 2 - 1) * math.tan(math.radians(frame.fov_deg[axis]) / 2) + kappa * (x - c)
    return np.broadcast_to(x, (n, a)), t


def source_index(src: Frame, dst: Frame, axis: int, dz: float):
    """Source ``(i, j)`` of each destination (hogel, direction), ``(N', A')`` arrays; ``dst`` at ``src.z + dz``."""
    x_dst, t = pixel_rays(dst, axis, src.z + dz)
    x = x_dst - dz * t  # the ray where it crosses the source plane
    n, a = src.hogels[axis], src.directions[axis]
    w, c = src.size[axis], src.center[axis]
    i = ((x - c) / w + 0.5) * n - 0.5
    kappa = 0.0 if src.convergence is None else -1.0 / (src.convergence - src.z)
    j = (((t - kappa * (x - c)) / math.tan(math.radians(src.fov_deg[axis]) / 2)) + 1) / 2 * a - 0.5
    return i, j


def _in_band(i, j, n, a, slack=1e-9):
    return (i >= -0.5 - slack) & (i <= n - 0.5 + slack) & (j >= -0.5 - slack) & (j <= a - 0.5 + slack)


def translate_map_coordinates(lf: np.ndarray, src: Frame, dst: Frame, dz: float, order: int = 1):
    """``lf (C, H, W)`` translated with ``map_coordinates`` on the 4D array ``(Ny, Ay, Nx, Ax)``.

    Returns ``(out (C, H', W'), mask (H', W'))``.
    """
    (nx, ny), (ax, ay) = src.hogels, src.directions
    (mx, my), (bx, by) = dst.hogels, dst.directions
    ix, jx = source_index(src, dst, 0, dz)
    iy, jy = source_index(src, dst, 1, dz)
    valid = _in_band(iy, jy, ny, ay)[:, :, None, None] & _in_band(ix, jx, nx, ax)[None, None]
    coords = [
        np.broadcast_to(np.clip(iy, 0, ny - 1)[:, :, None, None], valid.shape),
        np.broadcast_to(np.clip(jy, 0, ay - 1)[:, :, None, None], valid.shape),
        np.broadcast_to(np.clip(ix, 0, nx - 1)[None, None], valid.shape),
        np.broadcast_to(np.clip(jx, 0, ax - 1)[None, None], valid.shape),
    ]
    out = []
    for plane in lf.astype(np.float64):
        vol = plane.reshape(ny, ay, nx, ax)
        sampled = ndimage.map_coordinates(vol, coords, order=order, mode="nearest")
        out.append(np.where(valid, sampled, 0.0).reshape(my * by, mx * bx))
    return np.stack(out), valid.reshape(my * by, mx * bx)


def _cubic(t, a=-0.75):
    """Keys' cubic convolution kernel (``a = -0.75``, as PyTorch's bicubic)."""
    t = np.abs(t)
    return np.where(t <= 1, ((a + 2) * t - (a + 3)) * t * t + 1,
                    np.where(t < 2, ((a * t - 5 * a) * t + 8 * a) * t - 4 * a, 0.0))


def _weights_1d(u, n, mode):
    """Dense ``(len(u), n)`` interpolation weights of positions ``u`` (clamped into ``[0, n-1]``)."""
    u = np.clip(u, 0, n - 1)
    out = np.zeros((u.size, n))
    rows = np.arange(u.size)
    if mode == "nearest":
        np.add.at(out, (rows, np.rint(u).astype(int)), 1.0)
        return out
    f = np.floor(u)
    taps = range(0, 2) if mode == "bilinear" else range(-1, 3)
    for k in taps:
        idx = f + k
        w = np.maximum(0.0, 1 - np.abs(u - idx)) if mode == "bilinear" else _cubic(u - idx)
        np.add.at(out, (rows, np.clip(idx, 0, n - 1).astype(int)), w)
    return out


def axis_operator(src: Frame, dst: Frame, axis: int, dz: float, mode: str):
    """The linear map of one axis from source (hogel, direction) samples to destination ones:
    ``(N'·A', N·A)``, rows zero where the ray has no data."""
    i, j = source_index(src, dst, axis, dz)
    n, a = src.hogels[axis], src.directions[axis]
    wi = _weights_1d(i.ravel(), n, mode)
    wj = _weights_1d(j.ravel(), a, mode)
    op = (wi[:, :, None] * wj[:, None, :]).reshape(i.size, n * a)
    return op * _in_band(i, j, n, a).reshape(-1, 1)


def translate_tensor_product(lf: np.ndarray, src: Frame, dst: Frame, dz: float, mode: str):
    """``lf (C, H, W)`` translated as ``Op_y · L · Op_xᵀ``: 4D interpolation as a product of 1D weights."""
    op_x = axis_operator(src, dst, 0, dz, mode)
    op_y = axis_operator(src, dst, 1, dz, mode)
    return np.stack([op_y @ plane @ op_x.T for plane in lf.astype(np.float64)])
