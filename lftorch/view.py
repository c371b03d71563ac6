"""The display simulator (the seed paper's §2.4): perspective views rendered from a light field.

A pinhole at ``eye = (x, y, z)`` looks along +z. Pixel ``(r, c)`` of a ``W×H`` view has slopes::

    sx = ((c + 0.5) / W · 2 − 1) · tan(h / 2)
    sy = ((r + 0.5) / H · 2 − 1) · tan(h / 2) · H / W

Its ray is looked up in the light field where it crosses the frame's plane: position ``eye + s·(z_f − z_e)``,
slope ``s``, mapped to hogel and direction indices by the frame's inverse affine map and interpolated
4D-multilinearly (0 outside the light field). Like translation, the lookup is separable: columns depend only
on the x-axis of the frame and rows only on the y-axis, so it runs on the same kernel
(:func:`lftorch.translation.sample_rays`).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .frame import Frame
from .translation import MODES, check_light_field as _check_lf, ray_mask as _mask, sample_rays

__all__ = ["render", "pinhole_slopes"]


def pinhole_slopes(fov_deg: float, size: tuple[int, int], device=None) -> tuple[Tensor, Tensor]:
    """Slopes ``(sx (W,), sy (H,))`` of a ``size = (W, H)`` pinhole view with horizontal field of view ``fov_deg``."""
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must lie in (0, 180), got {fov_deg}")
    width, height = size
    if width < 1 or height < 1:
        raise ValueError(f"size must be (W, H) with W, H >= 1, got {size}")
    half = math.tan(math.radians(fov_deg) / 2)
    kw = dict(dtype=torch.float64, device=device)
    sx = ((torch.arange(width, **kw) + 0.5) / width * 2 - 1) * half
    sy = ((torch.arange(height, **kw) + 0.5) / height * 2 - 1) * half * height / width
    return sx, sy


def render(lf: Tensor, frame: Frame, eye, fov_deg: float, size: tuple[int, int], *, mode: str = "bilinear",
           return_mask: bool = False) -> Tensor | tuple[Tensor, Tensor]:
    """Render the view a pinhole at ``eye`` sees of a light field.

    Args:
        lf: integral image of ``frame``, ``(B, C, Ny·Ay, Nx·Ax)`` or ``(C, Ny·Ay, Nx·Ax)``.
        frame: its frame.
        eye: ``(x, y, z)`` — floats, a tensor ``(3,)`` or one per sample ``(B, 3)``; differentiable.
        fov_deg: horizontal field of view of the view.
        size: ``(W, H)`` of the view in pixels.
        mode: interpolation, ``"bilinear"`` (4D multilinear) by default.
        return_mask: also return where the view's rays met the light field.

    Returns:
        ``(B, C, H, W)`` (``(C, H, W)`` for an unbatched input), and the mask ``(B, 1, H, W)`` if asked.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    _check_lf(lf, frame)
    unbatched = lf.ndim == 3
    x = lf.unsqueeze(0) if unbatched else lf
    batch = x.shape[0]
    eye = torch.as_tensor(eye, device=x.device)
    if eye.shape not in ((3,), (batch, 3)):
        raise ValueError(f"eye must be (x, y, z) or a tensor ({batch}, 3), got shape {tuple(eye.shape)}")
    eye = eye.to(torch.float64).expand(batch, 3)
    sx, sy = pinhole_slopes(fov_deg, size, device=x.device)
    depth = frame.z - eye[:, 2:3]  # (B, 1): from the eye to the frame's plane
    coords = []
    for axis, slopes in ((0, sx), (1, sy)):
        position = eye[:, axis:axis + 1] + slopes * depth  # (B, K)
        inverse = frame.inverse_affine(axis).to(x.device)
        i = inverse[0, 0] * position + inverse[0, 1] * slopes + inverse[0, 2]
        j = inverse[1, 0] * position + inverse[1, 1] * slopes + inverse[1, 2]
        coords.append((i, j))
    (ix, jx), (iy, jy) = coords
    # columns: one ray per column (M = 1, K = W); rows: one per row (M = H, K = 1)
    out, valid_x, valid_y = sample_rays(x, frame, (ix[:, None, :], jx[:, None, :]),
                                        (iy[:, :, None], jy[:, :, None]), mode)
    out = out[0] if unbatched else out
    if not return_mask:
        return out
    mask = _mask(valid_x, valid_y).to(lf.dtype)
    return out, (mask[0] if unbatched else mask)
